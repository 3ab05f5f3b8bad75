# bench/daemon: see docs/ARCHITECTURE.md
