"""The phone <-> controller infrared link: SIR framing, an IrLAP subset, an MCP2150 secondary, pacing and faults.

Layers, bottom up (each a push-based engine or a ByteStream wrapper, never a thread):
  sir       bytes <-> frames (stuffing, FCS, receive state machine)
  faults    a ByteStream wrapper that corrupts, drops and cuts the wire, seeded
  pacing    a ByteStream wrapper that delivers bytes at the baud rate, in virtual time
  irlap     the link state machines: primary (phone) and secondary (MCP2150)
  mcp2150   the chip as the controller sees it: a UART byte stream with CTS and carrier-detect lines
  link      the endpoints the rest of maslam uses: PhoneLink and Mcp2150Link, pumped with `pump(now_us)`
See docs/irda.md.
"""
