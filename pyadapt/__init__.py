"""pyadapt: output-feedback adaptive robot control (reference, simulator, CLI)."""
