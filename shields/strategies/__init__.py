"""How the joint QP is split: one centralized QP (``centralized``), or one per agent with the pair
rows shared out (``decentralized``, ``neighbour_bound``) and neighbourhoods re-solved jointly
(``cluster``)."""
