"""Device plumbing that more than one service's devices share (info, chunks, lifecycle,
history, replay of a recording)."""
