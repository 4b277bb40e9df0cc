"""The ``rl`` extra (stable-baselines3 and torch): its import, with an error that says how to
install it::

    pip install torch==2.13.0 && pip install 'marine-shield[rl]'
"""

from __future__ import annotations

INSTALL_HINT = ("stable-baselines3 is not installed; install the RL extra with "
                "`pip install torch==2.13.0` then `pip install 'marine-shield[rl]'`")


def require_sb3():
    """The ``stable_baselines3`` module, or an ImportError that names the extra to install."""
    try:
        import stable_baselines3
    except ImportError as err:  # torch missing also lands here
        raise ImportError(f"{INSTALL_HINT} ({err})") from err
    return stable_baselines3
