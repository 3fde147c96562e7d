"""How long an SDU takes over the air, and whether the radio can hear the peer at all.

Bluetooth basic mode has no L2CAP retransmission, but the baseband retransmits every packet until it is
acknowledged (the flush timeout defaults to infinite), so a poor link shows up as latency, and a link that hears
nothing for the supervision timeout is dropped. The model therefore turns distance into a per-packet loss
probability and draws the number of baseband retransmissions; beyond the range the link is silent. Air time comes
from the real ACL packet types (DH1/3/5 or 3-DH1/3/5), one reply slot after each packet, which reproduces the
723 kbit/s and ~2.1 Mbit/s that phones achieve in practice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import constants as c

RATES = {"basic": c.BASIC_RATE_PACKETS, "edr": c.EDR_3M_PACKETS}
MAX_RETRANSMISSIONS = 10_000  # cap on one packet's baseband retries, so a loss of 0.9999 cannot stall a run


@dataclass(frozen=True)
class LinkModel:
    """Radio parameters shared by every link of a device. Distances in metres, times in microseconds."""

    rate: str = "edr"  # "basic" (723 kbit/s) or "edr" (3 Mbit/s modulation, ~2.1 Mbit/s usable)
    host_latency_us: int = 4_000  # host stack + HCI transport, each way
    jitter_us: int = 2_500  # uniform 0..jitter added to each SDU (scheduling, slot alignment)
    range_m: float = c.CLASS2_RANGE_M  # beyond this the radios cannot hear each other
    loss_start_m: float = 7.0  # below this only base_loss applies
    base_loss: float = 0.0  # per baseband packet, at close range
    edge_loss: float = 0.9  # per baseband packet, just inside range_m (grows quadratically from loss_start_m)
    latency_growth_us_per_m: int = 1_000  # extra host-visible latency per metre beyond loss_start_m
    supervision_timeout_us: int = c.LINK_SUPERVISION_TIMEOUT_US
    supervision_check_us: int = 100_000  # how often a link re-evaluates range (the baseband polls continuously)
    paging_min_us: int = c.PAGING_MIN_US
    paging_max_us: int = c.PAGING_MAX_US
    page_timeout_us: int = c.PAGE_TIMEOUT_US
    signalling_timeout_us: int = 10_000_000  # L2CAP RTX for connect/configure/disconnect requests

    def __post_init__(self) -> None:
        if self.rate not in RATES:
            raise ValueError(f"LinkModel.rate {self.rate!r}: expected one of {', '.join(RATES)}")
        if not 0.0 <= self.base_loss <= self.edge_loss < 1.0:
            raise ValueError(f"LinkModel loss: need 0 <= base_loss <= edge_loss < 1, got {self.base_loss}, "
                             f"{self.edge_loss}")
        if not 0.0 <= self.loss_start_m <= self.range_m:
            raise ValueError(f"LinkModel: need 0 <= loss_start_m <= range_m, got {self.loss_start_m}, {self.range_m}")
        for name in ("host_latency_us", "jitter_us", "latency_growth_us_per_m", "paging_min_us"):
            if getattr(self, name) < 0:
                raise ValueError(f"LinkModel.{name} must be >= 0")
        if self.paging_max_us < self.paging_min_us:
            raise ValueError("LinkModel: paging_max_us < paging_min_us")
        if self.supervision_check_us <= 0 or self.supervision_timeout_us <= 0:
            raise ValueError("LinkModel: supervision times must be positive")

    # --- link quality

    def in_range(self, distance_m: float) -> bool:
        return distance_m < self.range_m

    def packet_loss(self, distance_m: float) -> float:
        """Probability that one baseband packet is lost (and retransmitted) at this distance (in range)."""
        if distance_m <= self.loss_start_m:
            return self.base_loss
        span = max(self.range_m - self.loss_start_m, 1e-9)
        frac = min((distance_m - self.loss_start_m) / span, 1.0)
        return self.base_loss + (self.edge_loss - self.base_loss) * frac * frac

    def extra_latency_us(self, distance_m: float) -> int:
        return int(self.latency_growth_us_per_m * max(0.0, distance_m - self.loss_start_m))

    # --- air time

    def packets_for(self, acl_bytes: int) -> list[tuple[int, int]]:
        """The ACL packets (payload, slots) that carry `acl_bytes`: full largest packets, then the smallest fit."""
        table = RATES[self.rate]
        biggest_payload, biggest_slots = table[-1]
        packets = []
        remaining = acl_bytes
        while remaining > biggest_payload:
            packets.append((biggest_payload, biggest_slots))
            remaining -= biggest_payload
        for payload, slots in table:
            if remaining <= payload:
                packets.append((remaining, slots))
                break
        return packets

    def air_time_us(self, acl_bytes: int, loss: float, rng: np.random.Generator) -> int:
        """Air time including baseband retransmissions drawn at loss probability `loss` per packet."""
        total = 0
        for _payload, slots in self.packets_for(acl_bytes):
            attempts = 1
            if loss > 0.0:
                attempts = min(int(rng.geometric(1.0 - loss)), MAX_RETRANSMISSIONS + 1)
            total += attempts * (slots + 1) * c.SLOT_US
        return total

    def jitter(self, rng: np.random.Generator) -> int:
        return int(rng.integers(0, self.jitter_us + 1)) if self.jitter_us else 0

    def paging_delay_us(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.paging_min_us, self.paging_max_us + 1))

    def nominal_rate_bps(self) -> float:
        payload, slots = RATES[self.rate][-1]
        return payload * 8 / ((slots + 1) * c.SLOT_US * 1e-6)
