# bench/brdf: see docs/ARCHITECTURE.md
