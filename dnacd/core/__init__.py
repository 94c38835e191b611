"""The pure core: vehicle state, watchdog, the control step (no I/O, no asyncio)."""
