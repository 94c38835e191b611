"""The MAVLink link: endpoint strings, asyncio transports (UDP, serial), the
pymavlink MAVLink 2 codec with signing, and link statistics. Knows nothing of
the controller."""
