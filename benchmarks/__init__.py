"""Speed and FDI-quality benchmarks of the IMM-FDI against its peer baselines (docs/architecture.md)."""
