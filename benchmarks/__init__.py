"""Speed and FDI-quality benchmarks of the IMM-FDI against its peer baselines (DESIGN.md §3)."""
