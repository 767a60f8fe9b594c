"""What a job needs of this machine, estimated by the job's owner and checked in its preflight, before any work."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

__all__ = ["check_memory", "check_disk"]


def _gib(size: int) -> str:
    return f"{size / 2**30:.1f} GiB"


def _sizes(sizes: dict) -> str:
    return ", ".join(f"{key}={value}" for key, value in sizes.items())


def check_memory(needed: int, sizes: dict) -> None:
    """One line before any work when ``sizes`` need more memory (their owner's estimate) than this machine has."""
    total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    if needed > total:
        raise ValueError(f"{_sizes(sizes)} need about {_gib(needed)} of memory (estimated), this machine has {_gib(total)}")


def check_disk(needed: int, out: str, sizes: dict) -> None:
    """One line before any work when a dataset of ``needed`` bytes does not fit where ``out`` is (what it holds counts as free)."""
    path = Path(out).absolute()
    held = sum(file.stat().st_size for file in path.rglob("*") if file.is_file()) if path.is_dir() else 0
    while not path.exists():
        path = path.parent
    free = shutil.disk_usage(path).free + held
    if needed > free:
        raise ValueError(f"{_sizes(sizes)} need about {_gib(needed)} of disk (estimated), {out} has {_gib(free)} free")
