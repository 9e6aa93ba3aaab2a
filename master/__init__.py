"""flexbridge.master: the surgeon's side (SpaceMouse in, joint-velocity commands out)."""
