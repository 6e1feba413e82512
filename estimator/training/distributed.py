"""Data-parallel training under ``torchrun`` (docs/reproduction.md, "Training on more than one machine").

``torchrun`` starts one process per device and sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` and the
rendezvous address; :func:`init_from_env` joins that process group (gloo on CPU, NCCL on CUDA) and
:func:`active` hands the training loop a :class:`DataParallel` session. Gradients are averaged by
torch's ``DistributedDataParallel``; nothing here averages gradients by hand.

The run is the single-process run, split: every rank draws the same global batches in the same
order from the same seed (the data order does not depend on the world size), and rank ``r`` trains
on elements ``r, r + W, r + 2W, …`` of each global batch, as ``DistributedSampler`` shards a dataset.
The per-rank batch is therefore ``batch_size / W`` and the global batch stays ``batch_size``. Each
rank's loss is its share of the *global* batch mean (its sum of squared errors over the global count
of supervised outputs, times ``W``), so that DDP's gradient mean is the gradient of the
single-process loss. The loss values the EMA balancer and the progress bar read are the global
batch means (one ``all_reduce`` of the detached per-task sums per step); validation is sharded the
same way and summed. With dropout 0 (the default) the models of 1 and W processes differ only by
floating-point summation order (tests/estimator/test_distributed_training.py).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from estimator.training.device import resolve_device
from estimator.training.losses import Batch, BatchSource, task_losses
from estimator.training.tcn import TCN

# Environment variables torchrun sets for every process it starts.
TORCHRUN_ENV: tuple[str, ...] = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


def launched_by_torchrun() -> bool:
    """True when this process is one of several that ``torchrun`` started (``WORLD_SIZE`` > 1)."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def backend_for(device: torch.device) -> str:
    """NCCL for CUDA devices, gloo for the CPU."""
    return "nccl" if device.type == "cuda" else "gloo"


def rank_device(device_name: str) -> torch.device:
    """The device of this rank: ``cuda:LOCAL_RANK`` when CUDA is asked for (or ``auto`` finds it), else the CPU."""

    device = resolve_device(device_name)
    if device.type == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        if local >= torch.cuda.device_count():
            raise ValueError(f"LOCAL_RANK {local} but only {torch.cuda.device_count()} CUDA device(s) on this node")
        return torch.device("cuda", local)
    return device


@dataclass(frozen=True)
class DataParallel:
    """This process's place in the group and the device it trains on."""

    rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """Rank 0 alone writes files, logs and shows progress bars."""
        return self.rank == 0

    @property
    def backend(self) -> str:
        return backend_for(self.device)

    def describe(self) -> dict[str, object]:
        """Provenance of the run: world size and backend."""
        return {"world_size": self.world_size, "backend": self.backend}

    def wrap(self, model: TCN) -> DistributedDataParallel:
        """``model`` (already on :attr:`device`) under DDP; its parameters are broadcast from rank 0."""
        ids = [self.device.index] if self.device.type == "cuda" else None
        return DistributedDataParallel(model, device_ids=ids)

    def shard(self, batch: Batch) -> Batch:
        """This rank's elements ``rank::world_size`` of a global batch (DistributedSampler's interleaving)."""

        s = slice(self.rank, None, self.world_size)
        mask = None if batch.mask is None else batch.mask[s]
        return Batch(batch.x[s], batch.y[s], batch.stance[s], mask, batch.push_off_weight)

    def _global_count(self, batch: Batch) -> int:
        return int(batch.mask.sum()) if batch.mask is not None else len(batch.y)

    def task_losses(self, net: torch.nn.Module, batch: Batch) -> list[torch.Tensor]:
        """Per-task losses of the global ``batch`` trained on this rank's shard.

        Each returned tensor has the *value* of the global batch mean (what the single-process loop
        computes) and the *gradient* of this rank's share times ``world_size``, which DDP's mean turns
        into the gradient of the global mean.
        """

        n_global = self._global_count(batch)
        sums = task_losses(net, self.shard(batch), reduction="sum")
        scale = self.world_size / max(n_global, 1)
        local = [s * scale for s in sums]
        totals = torch.stack([s.detach() for s in sums])
        dist.all_reduce(totals)
        values = totals / max(n_global, 1)
        return [loc + (values[k] - loc.detach()) for k, loc in enumerate(local)]

    def mean_task_losses(self, model: TCN, source: BatchSource) -> list[float]:
        """Per-task losses over every window of ``source``, each rank scoring its shard of every batch."""

        was_training = model.training
        model.eval()
        totals: torch.Tensor | None = None
        with torch.no_grad():
            for batch in source.batches(None):
                sums = torch.stack(task_losses(model, self.shard(batch), reduction="sum"))
                totals = sums if totals is None else totals + sums
        model.train(was_training)
        assert totals is not None
        dist.all_reduce(totals)
        return [float(t) / source.n_windows for t in totals]


def active() -> DataParallel | None:
    """The session of an initialised process group with more than one rank, else None (a plain run)."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() < 2:
        return None
    return _SESSION


_SESSION: DataParallel | None = None


def init_from_env(device_name: str = "auto") -> DataParallel | None:
    """Join the process group ``torchrun`` described in the environment; None outside ``torchrun``.

    The backend follows the device: NCCL on ``cuda:LOCAL_RANK``, gloo on the CPU.
    """
    global _SESSION
    if not launched_by_torchrun():
        return None
    missing = [k for k in TORCHRUN_ENV if k not in os.environ]
    if missing:
        raise ValueError(f"WORLD_SIZE > 1 but {', '.join(missing)} not set: start the run with torchrun")
    device = rank_device(device_name)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend_for(device))
    _SESSION = DataParallel(dist.get_rank(), dist.get_world_size(), device)
    return _SESSION


def shutdown(wait: bool = True) -> None:
    """Leave the process group; with ``wait`` all ranks first wait for each other (not after a failure,
    where the others may be gone: torchrun then stops the whole group)."""
    global _SESSION
    if dist.is_available() and dist.is_initialized():
        if wait:
            dist.barrier()
        dist.destroy_process_group()
    _SESSION = None


@contextmanager
def session(device_name: str = "auto") -> Iterator[DataParallel | None]:
    """:func:`init_from_env` for the duration of a command, then :func:`shutdown`."""
    ctx = init_from_env(device_name)
    try:
        yield ctx
    except BaseException:
        if ctx is not None:
            shutdown(wait=False)
        raise
    if ctx is not None:
        shutdown()
