"""chairpilot hardware backends and device emulators: the serial motor controller and its emulator.

Every backend implements :class:`chairpilot.hw_io.base.Backend` and passes one conformance suite (H6).
hw_io may import runtime types; it never imports the design stage.
"""
