"""The QP from the rows and its solution: the structure (``structure``), assembly (``qp``), the
solvers (``solver``, warm ``sessions``) and the batch solvers of many small QPs (``batch_qp``,
``batch_ipm``, ``batch_blocks``)."""
