"""egonorm_server: the live server: configuration, ingest, pipeline, broadcast, outputs, HTTP,
protocol and calibration.

The only package with I/O and per-frame state; the computation lives in :mod:`egonorm_core`,
the command line in :mod:`egonorm_cli`, the offline evaluation in :mod:`egonorm_eval`.
"""

__version__ = "0.1.0"
