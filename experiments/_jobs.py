"""Run an experiment's independent jobs in this process or a spawn pool, with a progress bar."""

from __future__ import annotations

import multiprocessing as mp

from tqdm.auto import tqdm


def run_jobs(fn, jobs: list, workers: int, desc: str, unit: str, quiet: bool = False) -> list:
    """``[fn(job) for job in jobs]``, in job order, on ``workers`` spawned processes (``fn`` must be
    importable: a module-level function) or here when ``workers <= 1``."""
    out = []
    with tqdm(total=len(jobs), desc=desc, unit=unit, disable=quiet) as bar:
        if workers <= 1:
            for job in jobs:
                out.append(fn(job))
                bar.update()
        else:
            with mp.get_context("spawn").Pool(workers) as pool:
                for result in pool.imap(fn, jobs):
                    out.append(result)
                    bar.update()
    return out
