# tests/health: see docs/ARCHITECTURE.md
