# tests/load (issue 8)
