# tests/brdf: see docs/ARCHITECTURE.md
