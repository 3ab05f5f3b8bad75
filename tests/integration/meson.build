# integration tests: filled in by the daemon issue.
