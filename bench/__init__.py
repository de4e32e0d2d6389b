"""Benchmarks and the speed-against-error report; run each from the repository root as
``.venv/bin/python -m bench.NAME`` (bench_map, bench_haze, bench_streaks, bench_exact_hard,
bench_hard_faces, report)."""
