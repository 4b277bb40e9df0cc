"""Benchmark sweeps: the grid and one cell's runner (``cells``), executors (Ray, a process pool;
``executors``) and the table, summary and plots (``report``)."""
