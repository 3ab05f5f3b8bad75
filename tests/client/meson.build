# tests/client: see docs/ARCHITECTURE.md
