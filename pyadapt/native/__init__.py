"""Bindings to the generated C: the cffi build of a robot's generated code and the C runtime
(bindings), and the native benchmark programs against Pinocchio (pinbench)."""
