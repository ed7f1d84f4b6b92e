"""Checks of the generated C beyond the unit tests: strict compiles and
symbols (`strict`), MISRA C:2012 (`misra`), libFuzzer (`fuzz`), Cortex-M4F
size and stack (`size`), processor-in-the-loop on the emulated target
(`pil_target`, `pil`), and the benchmarks (`bench_step`, `bench_batch`).
Each runs as a `wmrslip check ...` or `wmrslip bench` subcommand."""
