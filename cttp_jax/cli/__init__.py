"""The console commands of cttp_jax, one module each (see pyproject.toml).

Each module has `main(argv=None)`, pure and callable in-process (tests call
it), and `run()`, the console entry: `runtime.setup()` first, then
`main(sys.argv[1:])`. cttp-sweep and cttp-baselines have the same run() beside
their own main(), outside the library.
"""
