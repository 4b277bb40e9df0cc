"""Timing harness of the benchmark scripts: cases timed in interleaved rounds and the env they
time (``rounds``), per-step summaries and targets (``stats``), the result JSON and figure
(``output``), the flags every benchmark takes (``cli``), per-step shield timings of episodes
(``step_timings``), the shielded step's cases (``shield_cases``) and its sweep over shield
strategies (``shield_modes``)."""
