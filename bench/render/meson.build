# bench/render: see docs/ARCHITECTURE.md
