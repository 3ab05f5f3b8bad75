# bench/report: see docs/ARCHITECTURE.md
