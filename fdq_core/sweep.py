"""A resumable sweep runner: many independent runs, each storing its result as it finishes.

A run is identified by its cell (algorithm, pretraining rate, dataset fraction, seed, ...); a cell
whose `result.json` exists is skipped, so rerunning a sweep only does what is missing. Runs go to a
local process pool by default (one torch thread per worker, as many workers as cores), or to Ray
(`backend="ray"`: a local Ray by default, a cluster by `address`) when a user outgrows one machine.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from multiprocessing import active_children, get_context
from pathlib import Path
from typing import Any

from fdq_core.atomic import atomic_write_text
from fdq_core.errors import FdqError

RESULT_FILE = "result.json"
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class Cell:
    """One run of a study."""

    algo: str
    pretrain_rate: float
    fraction: float
    seed: int
    condition: str = "default"  # e.g. the reward labelling ("sparse", "shaped")
    # a named variant instead of rate and fraction (the online study's "vanilla", "random", "dataset", "joint")
    variant: str = ""

    @property
    def key(self) -> str:
        if self.variant:
            return f"{self.condition}/{self.algo}/{self.variant}/seed{self.seed}"
        return f"{self.condition}/{self.algo}/pre{self.pretrain_rate:g}/frac{self.fraction:g}/seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        """Its fields; without `variant` when there is none, as cells were written before it existed."""
        out = asdict(self)
        if not self.variant:
            del out["variant"]
        return out


def cell_dir(root: str | os.PathLike, cell: Cell) -> Path:
    return Path(root) / cell.key


def load_results(root: str | os.PathLike) -> list[dict[str, Any]]:
    """Every finished run's result under `root`."""
    return [json.loads(p.read_text()) for p in sorted(Path(root).rglob(RESULT_FILE))]


def pending(cells: Iterable[Cell], root: str | os.PathLike) -> list[Cell]:
    return [c for c in cells if not (cell_dir(root, c) / RESULT_FILE).exists()]


def write_result(run_dir: Path, result: dict[str, Any]) -> None:
    """Atomic: a crash mid-write never leaves a result that looks finished."""
    atomic_write_text(run_dir / RESULT_FILE, json.dumps(result, indent=2))


def exit_with_parent(parent_pid: int) -> None:
    """Pool-worker initializer: a sweep killed with SIGTERM (or SIGKILL) takes no signal to its workers,
    which would go on training and writing into the results folder; each worker leaves when its parent
    is gone (a checkpoint or result cut short is never half-written: both are atomic)."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(143)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _run_and_store(run_fn: Callable[..., dict[str, Any]], cell: Cell, root: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)  # workers share the cores: one thread each beats oversubscription
    run_dir = cell_dir(root, cell)
    result = {"cell": cell.to_dict(), **run_fn(cell, run_dir, **kwargs)}
    write_result(run_dir, result)
    return result


def _run_on_ray(todo: Sequence[Cell], run_fn: Callable[..., dict[str, Any]], root: str, address: str | None,
                on_result: Callable[[dict[str, Any]], None] | None, kwargs: dict[str, Any]) -> list[dict[str, Any]]:
    """run_sweep's cells on a Ray cluster (backend "ray"), one fresh worker process per run."""
    results: list[dict[str, Any]] = []
    try:
        import ray
    except ImportError:
        raise RuntimeError("backend 'ray' needs Ray: pip install -e '.[ray]' (or use backend 'local')") from None
    started = not ray.is_initialized()
    # ray.init replaces the SIGTERM handler (with sys.exit) and adds a C-level one that dumps a stack:
    # put the caller's back, so a stopped sweep follows the shutdown rule (fdq_core.shutdown)
    main = threading.current_thread() is threading.main_thread()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
    ray.init(address=address, ignore_reinit_error=True)
    for signum, handler in handlers.items():
        if handler is not None:
            signal.signal(signum, handler)
    # max_calls=1: a fresh worker process per run, as the local pool does (nothing a run leaves
    # behind reaches the next one)
    remote = ray.remote(num_cpus=1, max_calls=1)(_run_and_store)
    refs = [remote.remote(run_fn, cell, root, kwargs) for cell in todo]
    try:
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            result = ray.get(done[0])
            results.append(result)
            if on_result:
                on_result(result)
    except BaseException:  # interrupted (or a run failed): stop the others; checkpoints are atomic
        for ref in refs:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
    return results


def run_sweep(
    cells: Sequence[Cell],
    run_fn: Callable[..., dict[str, Any]],
    root: str | os.PathLike,
    workers: int = 0,
    backend: str = "local",
    address: str | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    **kwargs: Any,
) -> list[dict[str, Any]]:
    """Run every cell not finished yet; returns the results of this call.

    `run_fn(cell, run_dir, **kwargs) -> dict` must be a module-level function (it is pickled to
    workers); it should itself resume from `run_dir` (fdq's Trainer does), so an interrupted run
    continues rather than restarts.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    todo = pending(cells, root)
    results: list[dict[str, Any]] = []
    if not todo:
        return results
    root = str(root)
    if backend == "ray":
        return _run_on_ray(todo, run_fn, root, address, on_result, kwargs)
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        for cell in todo:
            result = _run_and_store(run_fn, cell, root, kwargs)
            results.append(result)
            if on_result:
                on_result(result)
        return results
    # A fresh process per run: nothing a run leaves behind (a simulator, allocator growth, torch
    # state) reaches the next one. Seen: reused workers at 1.4 and 2.2 GB RSS after ten Lift runs each.
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), max_tasks_per_child=1,
                             initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
        futures = [pool.submit(_run_and_store, run_fn, cell, root, kwargs) for cell in todo]
        try:
            for future in as_completed(futures):
                result = future.result()
                results.append(result)
                if on_result:
                    on_result(result)
        except (KeyboardInterrupt, FdqError):
            # Leaving the `with` would wait for the running cells to finish: stop them instead (their
            # checkpoints are atomic, so a rerun resumes them); a run's refusal stops the sweep.
            pool.shutdown(wait=False, cancel_futures=True)
            for worker in active_children():
                worker.terminate()
            raise
    return results


def run_and_report(prog: str, cells: Sequence[Cell], run_fn: Callable[..., dict[str, Any]], root: str | os.PathLike,
                   report: Callable[[Path, Path], dict[str, Any]], show: Callable[[dict[str, Any]], None],
                   workers: int = 0, backend: str = "local", address: str | None = None, **kwargs: Any) -> int:
    """What a study tool's `run` does: the sweep under the shutdown rule (exit 130 / 143; results and
    checkpoints are atomic, so a rerun resumes), then its report (root/report), printed."""
    from fdq_core.shutdown import interrupt_on_signals, interrupted

    print(f"{prog}: {len(cells)} runs in {root}, {len(pending(cells, root))} runs to do", flush=True)
    try:
        with interrupt_on_signals():
            run_sweep(cells, run_fn, root, workers=workers, backend=backend, address=address, on_result=show,
                      **kwargs)
            rep = report(Path(root), Path(root) / "report")
    except KeyboardInterrupt as exc:
        return interrupted(prog, exc, "finished runs and checkpoints kept: run the same command again to resume")
    except FdqError as exc:  # a run refused its input (a dataset, a setting): one line, as every tool
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    print(rep["table"])
    return 0
