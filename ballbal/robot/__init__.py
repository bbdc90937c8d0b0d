"""KUKA FRI 1.x: wire codec, transport, client session, command limits."""

