"""Running a sweep's cells (:mod:`agents.sweep.cells`): as Ray tasks on an embedded local Ray or an
existing cluster, on a ``concurrent.futures`` process pool, or in turn; resumable.

Every finished cell is one JSON file under ``<out>/cells/``, named by the cell's parameters and
a hash of them and written atomically, so a later run of the same grid (or of a larger one)
skips the cells whose file is there.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from tqdm import tqdm

from agents.sweep.cells import Cell, SweepGrid, run_cell

EXECUTORS = ("ray", "pool", "serial")
RAY_HINT = "Ray is not installed; install the ray extra with `pip install -e '.[ray]'`"

log = logging.getLogger(__name__)


def require_ray():
    """The ``ray`` module, or an ImportError that names the extra to install."""
    try:
        import ray
    except ImportError as err:
        raise ImportError(f"{RAY_HINT} ({err})") from err
    return ray


def cell_path(out, cell: Cell) -> Path:
    return Path(out) / "cells" / f"{cell.key}.json"


def load_cell(out, cell: Cell) -> dict | None:
    """The saved result of ``cell`` under ``out``, or None when it is not finished."""
    path = cell_path(out, cell)
    if not path.exists():
        return None
    try:
        result = json.loads(path.read_text())
    except json.JSONDecodeError:
        log.warning("unreadable cell file %s: the cell is run again", path)
        return None
    return result if result.get("key") == cell.key else None


def save_cell(out, result: dict) -> dict:
    """Write one cell's result atomically (a half-written file never looks finished); returns
    it as it reads back."""
    path = Path(out) / "cells" / f"{result['key']}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".json.part")
    text = json.dumps(result, default=float)
    partial.write_text(text)
    partial.replace(path)
    return json.loads(text)


def _serial(cells, workers, address, done) -> float:
    for cell in cells:
        done(run_cell(cell))
    return 0.0


def _pool(cells, workers, address, done) -> float:
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("forkserver")) as pool:
        for future in as_completed([pool.submit(run_cell, cell) for cell in cells]):
            done(future.result())
    return 0.0


def _ray(cells, workers, address, done) -> float:
    """Cells as Ray tasks; an embedded local Ray (``num_cpus=workers``) unless ``address``
    names a cluster or Ray is already initialized. Returns the start-up time."""
    ray = require_ray()
    start = time.perf_counter()
    owned = not ray.is_initialized()
    if owned and address:
        ray.init(address=address, logging_level=logging.WARNING)
    elif owned:
        ray.init(num_cpus=workers, include_dashboard=False, logging_level=logging.WARNING)
    startup = time.perf_counter() - start
    try:
        task = ray.remote(num_cpus=1)(run_cell)
        pending = [task.remote(cell) for cell in cells]
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            for ref in finished:
                done(ray.get(ref))
    finally:
        if owned:
            ray.shutdown()
    return startup


_EXECUTORS = {"ray": _ray, "pool": _pool, "serial": _serial}


@dataclass
class SweepRun:
    """What one :func:`run_sweep` call did (``wall_s`` includes ``startup_s``)."""

    executor: str
    workers: int
    cells: int
    cells_run: int
    episodes_run: int
    wall_s: float
    startup_s: float
    cells_wall_s: float  # the run cells' own wall times, summed
    load_average: tuple  # the machine's 1-minute load before and after
    out: str
    results: list = dataclasses.field(default_factory=list, repr=False)

    @property
    def overhead_s(self) -> float:
        """Wall time beyond the cells' own, spread over the workers: start-up, scheduling,
        transfers, idle workers at the end."""
        return self.wall_s - self.cells_wall_s / self.workers

    def as_dict(self) -> dict:
        out = dataclasses.asdict(self)
        del out["results"]
        out["overhead_s"] = self.overhead_s
        return out


def run_sweep(grid: SweepGrid, out, executor: str = "ray", workers: int = 2,
              address: str | None = None, progress: bool = True) -> SweepRun:
    """Run the grid's unfinished cells on ``executor`` (``ray``, ``pool`` or ``serial``) with
    ``workers`` CPUs (serial: one), saving each under ``out/cells`` as it finishes;
    ``results`` holds every cell of the grid, finished before or now."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor={executor!r}: expected one of {EXECUTORS}")
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers={workers!r}: expected an integer >= 1")
    if executor == "ray":
        require_ray()
    workers = 1 if executor == "serial" else workers
    cells = grid.cells()
    results = {cell.key: load_cell(out, cell) for cell in cells}
    pending = [cell for cell in cells if results[cell.key] is None]
    bar = tqdm(total=len(cells), initial=len(cells) - len(pending), desc=f"sweep ({executor})",
               unit="cell", disable=not progress, dynamic_ncols=True)

    def done(result: dict) -> None:
        results[result["key"]] = save_cell(out, result)
        bar.update()

    load = os.getloadavg()[0]
    start = time.perf_counter()
    startup = _EXECUTORS[executor](pending, workers, address, done) if pending else 0.0
    wall = time.perf_counter() - start
    bar.close()
    return SweepRun(executor=executor, workers=workers, cells=len(cells), cells_run=len(pending),
                    episodes_run=sum(len(c.seeds) for c in pending), wall_s=wall,
                    startup_s=startup,
                    cells_wall_s=sum(results[c.key]["wall_s"] for c in pending),
                    load_average=(load, os.getloadavg()[0]), out=str(out),
                    results=[results[cell.key] for cell in cells])


def compare_executors(grid: SweepGrid, out, workers: int = 2, address: str | None = None,
                      progress: bool = True) -> list[SweepRun]:
    """The same grid from scratch on Ray (``out/ray``) and on a process pool (``out/pool``)
    with ``workers`` CPUs each, one after the other: their wall times compare."""
    folders = {executor: Path(out) / executor for executor in ("ray", "pool")}
    for folder in folders.values():
        if any((folder / "cells").glob("*.json")):
            raise ValueError(f"{folder} holds finished cells: timing the executors needs empty "
                             "folders (pick another --out or remove it)")
    return [run_sweep(grid, folder, executor, workers, address, progress)
            for executor, folder in folders.items()]
