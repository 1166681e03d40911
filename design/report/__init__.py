"""The design report of the main job: its experiments, figures and sections."""
