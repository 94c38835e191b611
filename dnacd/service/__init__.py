"""The daemon shell and its operations: asyncio, transports, CLI, control socket, systemd."""
