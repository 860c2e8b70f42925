"""Many logs at once: `inspectfly batch` and `inspectfly calibrate`.

One way data flows, as in the rest of the package:

- `logs`: which logs the paths name (files, directories, globs), and the per-log
  tables (labels, options) matched to them;
- `runner`: each log analysed as `analyze` would, in a child process of its own (a
  timeout kills it, a crash or a damaged log fails its row only), a few at a time;
- `cluster`: the same jobs on a Dask cluster;
- `summary`: the rows, the per-material spread, the confusion matrix, and the files;
- `calibrate`: a material library from labelled flights.

Only small results travel back from a worker: the report (a dict) and a row.
"""
