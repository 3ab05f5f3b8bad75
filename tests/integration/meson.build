# tests/integration: see docs/ARCHITECTURE.md
