"""The command line on top of fxgen: ``fxgen ...`` (:mod:`cli.main`), the jobs it runs
(:mod:`cli.jobs`, callable from scripts too) and the benchmarks (:mod:`cli.bench`).

The only package that imports both the geometry (:mod:`fxgen`) and the renderer (:mod:`render`).
"""
