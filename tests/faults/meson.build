# tests/faults (issue 8)
