"""Several marine_env envs behind one SB3 ``VecEnv`` (one shared policy over all their agents):
in this process (:class:`ConcatVecEnv`, envs stepped one after the other) or one env per worker
process (:func:`subproc_vec_env`). Workers build their env from a picklable factory inside the
subprocess, so nothing stepped (a shield's solver session) is ever pickled."""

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
        """Entries of several VecEnvs side by side; ``parts`` are stepped in turn (in process)
        or by worker processes (``remotes``)."""

        def __init__(self, parts=None, remotes=None, counts=None, spaces=None) -> None:
            self.parts, self.remotes = parts, remotes
            if parts is not None:
                counts = [p.num_envs for p in parts]
                spaces = (parts[0].observation_space, parts[0].action_space)
            self.counts = list(counts)
            self.bounds = np.cumsum([0, *self.counts])
            self._actions = None
            super().__init__(int(self.bounds[-1]), *spaces)

        def _call(self, command, per_part=None):
            n = len(self.counts)
            data = per_part if per_part is not None else [None] * n
            if self.parts is not None:
                return [getattr(p, command)(*(() if d is None else (d,)))
                        for p, d in zip(self.parts, data)]
            for remote, d in zip(self.remotes, data):
                remote.send((command, d))
            return [remote.recv() for remote in self.remotes]

        def seed(self, seed=None):
            seeds = [None if seed is None else int(seed) + j for j in range(len(self.counts))]
            return sum(self._call("seed", seeds), [])

        def reset(self):
            if self.parts is not None:
                obs = [p.reset() for p in self.parts]
                infos = [p.reset_infos for p in self.parts]
            else:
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
            if self.parts is not None:
                for p in self.parts:
                    p.close()
                return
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


def concat_vec_env(venvs):
    """One VecEnv over the entries of ``venvs`` (stepped in turn, in this process)."""
    return _classes()(parts=list(venvs))


def subproc_vec_env(factories, start_method: str = "forkserver"):
    """One VecEnv over ``factories`` (picklable callables returning a ``MarineVecEnv``), each
    built and stepped in its own worker process."""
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
    venv = _classes()(remotes=remotes, counts=[s[0] for s in specs], spaces=specs[0][1:])
    venv.processes = processes
    return venv
