# tests/render: see docs/ARCHITECTURE.md
