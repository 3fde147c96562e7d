"""Bluetooth constants the L2CAP emulator relies on, each with where it comes from.

Sources: Bluetooth Core Specification 2.0 + EDR (Vol 2 Part B baseband packet types and slots; Vol 3 Part A
L2CAP: channel ids, PSM rules, MTU, signalling codes), and the Symbian OS v9 (S60 3rd edition) Bluetooth headers
for the error codes an application on the Nokia 5500 sees (e32err.h for the generic ones, bt_sock.h for the
L2CAP ones, hcierrors for the HCI ones). See also ../../../shared/reference/links.md.
"""

from __future__ import annotations

# --- L2CAP (Core 2.0, Vol 3 Part A)
SIGNALLING_CID = 0x0001  # §2.1: the ACL-U signalling channel
FIRST_DYNAMIC_CID = 0x0040  # §2.1: dynamically allocated channel ids start here
LAST_DYNAMIC_CID = 0xFFFF
FIRST_USER_PSM = 0x1001  # §4.2: dynamically assigned PSMs; a PSM's least significant octet must be odd
LAST_PSM = 0xFFFF
DEFAULT_MTU = 672  # §5.1: default signalling MTU option value
MIN_MTU = 48  # §5.1: minimum MTU for a connection-oriented channel
MAX_MTU = 0xFFFF
SYMBIAN_BEST_OUTBOUND_MTU = 668  # Symbian reports this "for best performance": two DH5 baseband payloads
BASIC_HEADER_LEN = 4  # §3.1: length (2) + channel id (2), little endian

# Signalling command codes (§4)
SIG_COMMAND_REJECT = 0x01
SIG_CONNECTION_REQ = 0x02
SIG_CONNECTION_RSP = 0x03
SIG_CONFIGURE_REQ = 0x04
SIG_CONFIGURE_RSP = 0x05
SIG_DISCONNECTION_REQ = 0x06
SIG_DISCONNECTION_RSP = 0x07

# Connection response results (§4.3)
CONN_SUCCESS = 0x0000
CONN_PENDING = 0x0001
CONN_REFUSED_PSM = 0x0002
CONN_REFUSED_SECURITY = 0x0003
CONN_REFUSED_RESOURCES = 0x0004

# Configuration response results (§4.5) and the MTU option type (§5.1)
CONF_SUCCESS = 0x0000
CONF_UNACCEPTABLE = 0x0001
CONF_REJECTED = 0x0002
CONF_UNKNOWN_OPTIONS = 0x0003
OPTION_MTU = 0x01

# Command reject reasons (§4.1)
REJECT_NOT_UNDERSTOOD = 0x0000
REJECT_INVALID_CID = 0x0002

# --- Baseband (Core 2.0, Vol 2 Part B §6.5)
SLOT_US = 625
# (max user payload bytes, slots occupied) per ACL packet type, smallest first. A packet is followed by (at least)
# one slot for the peer's reply, so one packet costs (slots + 1) * 625 us of air time.
BASIC_RATE_PACKETS = ((27, 1), (183, 3), (339, 5))  # DH1, DH3, DH5: DH5 gives 339 B / 3.75 ms = 723.2 kbit/s
EDR_3M_PACKETS = ((83, 1), (552, 3), (1021, 5))  # 3-DH1, 3-DH3, 3-DH5: 1021 B / 3.75 ms = 2178 kbit/s
PAGE_TIMEOUT_US = 5_120_000  # HCI default Page_Timeout 0x2000 slots = 5.12 s
PAGING_MIN_US = 600_000  # links.md: paging a known device takes ~0.6-1.3 s on average
PAGING_MAX_US = 1_300_000
LINK_SUPERVISION_TIMEOUT_US = 20_000_000  # HCI default Link_Supervision_Timeout 0x7D00 slots = 20 s
CLASS2_RANGE_M = 10.0  # power class 2 (2.5 mW): ~10 m

# --- Symbian error codes an application sees
KErrNone = 0
KErrNotFound = -1
KErrArgument = -6
KErrAlreadyExists = -11
KErrInUse = -14
KErrNotReady = -18
KErrCouldNotConnect = -34
KErrDisconnected = -36
KErrTooBig = -40
KHCIErrorBase = -6000  # HCI errors are reported as KHCIErrorBase - <HCI error code>
KErrHCIPageTimeout = KHCIErrorBase - 0x04  # HCI error 0x04 Page Timeout
KL2CAPErrBase = -6300
KErrL2CAPBadResponse = KL2CAPErrBase - 4  # -6304
KErrHCILinkDisconnection = KL2CAPErrBase - 5  # -6305: link lost (supervision timeout, peer vanished)
KErrL2PeerDisconnected = KL2CAPErrBase - 10  # -6310: the peer closed the channel
KErrL2CAPAccessRequestDenied = KL2CAPErrBase - 11  # -6311
KErrL2CAPRequestTimeout = KL2CAPErrBase - 12  # -6312: a signalling request got no response in time

ERROR_NAMES = {
    value: name
    for name, value in dict(globals()).items()
    if name.startswith("KErr") and isinstance(value, int)
}


def error_name(code: int) -> str:
    return ERROR_NAMES.get(code, f"error {code}")
