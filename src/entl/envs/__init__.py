"""envs stage (see DESIGN.md)."""
