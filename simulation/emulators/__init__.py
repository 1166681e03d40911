"""The device emulators: simulated serial, WHILL and ODrive chairs behind a pty or a virtual CAN bus, byte for byte as the devices speak."""
