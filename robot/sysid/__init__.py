"""System identification of the twin's plant from recorded sessions, and a drift monitor (docs/system_id.md)."""
