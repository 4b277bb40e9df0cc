"""Several VecEnvs of marine_env scenarios (e.g. :class:`agents.rl.batch_vec_env.BatchVecEnv`s,
each a share of a batch) behind one SB3 ``VecEnv``, one per worker process
(:func:`subproc_vec_env`), one shared policy over all their agents. Workers build their VecEnv
from a picklable factory inside the subprocess, so nothing stepped (a shield's solver session)
is ever pickled."""

from __future__ import annotations

import multiprocessing as mp
from functools import cache

import numpy as np

from agents.rl.extra import require_sb3


def _worker(remote, parent, factory) -> None:
    parent.close()
    venv = factory()
    try:
        while True:
            command, data = remote.recv()
            if command == "step":
                remote.send(venv.step(data))
            elif command == "reset":
                obs = venv.reset()
                remote.send((obs, venv.reset_infos))
            elif command == "seed":
                remote.send(venv.seed(data))
            elif command == "spec":
                remote.send((venv.num_envs, venv.observation_space, venv.action_space))
            elif command == "get_attr":
                remote.send(venv.get_attr(data))
            elif command == "close":
                venv.close()
                remote.close()
                return
            else:
                raise ValueError(f"unknown command {command!r}")
    except (EOFError, KeyboardInterrupt):  # pragma: no cover - parent gone
        venv.close()


@cache
def _classes():
    require_sb3()
    from stable_baselines3.common.vec_env import VecEnv

    class _Concat(VecEnv):
        """Entries of several VecEnvs side by side, each stepped by its worker process."""

        def __init__(self, remotes, counts, spaces) -> None:
            self.remotes = remotes
            self.counts = list(counts)
            self.bounds = np.cumsum([0, *self.counts])
            self._actions = None
            super().__init__(int(self.bounds[-1]), *spaces)

        def _call(self, command, per_part=None):
            data = per_part if per_part is not None else [None] * len(self.counts)
            for remote, d in zip(self.remotes, data):
                remote.send((command, d))
            return [remote.recv() for remote in self.remotes]

        def seed(self, seed=None):
            """The parts seeded one after the other, each from the seed after the last one
            its predecessor used (the scenarios of all parts get distinct seeds)."""
            seeds = []
            for remote in self.remotes:
                remote.send(("seed", seed))
                used = remote.recv()
                seeds += used
                if seed is not None:
                    seed = max(s for s in used if s is not None) + 1
            return seeds

        def reset(self):
            obs, infos = zip(*self._call("reset"))
            self.reset_infos = sum((list(i) for i in infos), [])
            self._reset_seeds()
            self._reset_options()
            return np.concatenate(obs)

        def step_async(self, actions):
            self._actions = np.asarray(actions)

        def step_wait(self):
            parts = [self._actions[a:b] for a, b in zip(self.bounds[:-1], self.bounds[1:])]
            results = self._call("step", parts)
            obs, rewards, dones, infos = zip(*results)
            return (np.concatenate(obs), np.concatenate(rewards), np.concatenate(dones),
                    sum((list(i) for i in infos), []))

        def close(self):
            for remote in self.remotes:
                remote.send(("close", None))
            for process in self.processes:
                process.join(timeout=5)

        def get_attr(self, attr_name, indices=None):
            values = self._call("get_attr", [attr_name] * len(self.counts))
            flat = sum((list(v) for v in values), [])
            return [flat[i] for i in self._get_indices(indices)]

        def set_attr(self, attr_name, value, indices=None):
            raise NotImplementedError("set_attr on several marine envs")

        def env_method(self, method_name, *args, indices=None, **kwargs):
            raise NotImplementedError("env_method on several marine envs")

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._get_indices(indices))

    _Concat.__qualname__ = "ConcatVecEnv"
    return _Concat


def subproc_vec_env(factories, start_method: str = "forkserver"):
    """One VecEnv over ``factories`` (picklable callables returning a VecEnv, e.g.
    ``partial(agents.rl.training.batch_vec_env, config, share, first_seed)``), each built and
    stepped in its own worker process."""
    ctx = mp.get_context(start_method)
    remotes, processes = [], []
    for factory in factories:
        remote, work = ctx.Pipe()
        process = ctx.Process(target=_worker, args=(work, remote, factory), daemon=True)
        process.start()
        work.close()
        remotes.append(remote)
        processes.append(process)
    for remote in remotes:
        remote.send(("spec", None))
    specs = [remote.recv() for remote in remotes]
    venv = _classes()(remotes, [s[0] for s in specs], specs[0][1:])
    venv.processes = processes
    return venv
