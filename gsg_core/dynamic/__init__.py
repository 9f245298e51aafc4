"""Change detection in a revisited room: per-object verdicts, deletions, change events."""
