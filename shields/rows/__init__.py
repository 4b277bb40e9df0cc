"""The QP's rows at ``x_hat``: barrier and CLF terms (``rd2``), the fixed-time CLF row (``clf``),
the robust margins (``margins``, ``lipschitz``), the reverse-speed bound (``speed_limit``) and the
compiled stage that evaluates them all in one call (``stage``)."""
