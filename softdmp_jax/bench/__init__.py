"""The benchmarks behind docs/performance.md (`softdmp bench tabular | env | agents`), built
on the library's public API: `tabular` (QVI and tabular learning against float64 NumPy
loops), `env` (the MJX mazes' env-steps/s and physics accuracy against MuJoCo's C engine),
`agents` (the deep learner's batched step, and the device hours a planned grid needs), and
`profiling` (a device trace summed per kernel)."""
