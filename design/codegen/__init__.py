"""Generated C: the drive step and the NMPC step."""
