"""What a resumable checkpoint costs at a full 1M-transition replay buffer (N=3 agents).

Compares, with the replay buffer full (1,000,000 joint steps of simple_spread with 3 agents, the
rows the trainer stores):

- ``last_pt``: last.pt without the buffer (hidden 128, the default model, optimisers, RNGs);
- ``chunk_25k``: one append-only buffer chunk as written at a checkpoint 1,000 episodes
  (25,000 rows) after the previous one, plus ``chunk_120k`` (a 5-minute interval at ~400 rows/s);
- ``full_buffer_torch_save``: the whole buffer in one atomic torch.save file (saving everything
  every time);
- ``torchrl_checkpoint``: ``torchrl.checkpoint.Checkpoint(buffer=...)`` in directory format (its
  replay-buffer dump adapter);
- ``rebuild_from_chunks``: a resume's replay of the 1M rows from 40 chunk files into a fresh buffer.

Each is repeated ``--repeats`` times (median and all values in seconds, sizes in bytes) and
written to ``results/bench_checkpoint.json``. Run: ``python benchmarks/bench_checkpoint.py``.
Disk writes are fsynced where the code under test fsyncs; the numbers depend on the disk and on
other processes (the machine may be shared: see ``note`` in the output).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_actor_attn.checkpoint import (
    atomic_write_bytes,
    atomic_write_text,
    read_buffer_chunk,
    write_buffer_chunk,
)

ROOT = Path(__file__).resolve().parents[1]


def _rows(n: int, n_agents: int = 3, obs_dim: int = 18) -> TensorDict:
    """``n`` rows with the trainer's keys, dtypes and shapes."""
    agent = {"observation": torch.randn(n, n_agents, obs_dim), "action": torch.randint(0, 5, (n, n_agents))}
    nxt = {"agent": {"observation": torch.randn(n, n_agents, obs_dim), "reward": torch.randn(n, n_agents, 1),
                     "done": torch.zeros(n, n_agents, 1, dtype=torch.bool),
                     "terminated": torch.zeros(n, n_agents, 1, dtype=torch.bool)}}
    return TensorDict({"agent": agent, "next": nxt}, batch_size=[n])


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else path.stat().st_size


def _time(fn, repeats: int) -> dict:
    values = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        values.append(time.perf_counter() - t)
    return {"median_s": statistics.median(values), "all_s": values}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(ROOT / "results" / "bench_checkpoint.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.rows), batch_size=1024)
    step = 100_000
    for start in range(0, args.rows, step):
        buffer.extend(_rows(min(step, args.rows - start)))
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        from torchrl_actor_attn.training import TrainConfig, Trainer

        trainer = Trainer(TrainConfig(run_dir=str(tmp / "run"), progress=False))
        results["last_pt"] = _time(lambda: trainer.save("last.pt"), args.repeats)
        results["last_pt"]["bytes"] = _size(tmp / "run" / "last.pt")
        for name, n in (("chunk_25k", 25_000), ("chunk_120k", 120_000)):
            rows = buffer.storage.get(torch.arange(min(n, args.rows)))
            path = tmp / f"{name}.pt"
            results[name] = _time(lambda rows=rows, path=path: write_buffer_chunk(path, 0, rows), args.repeats)
            results[name]["bytes"] = _size(path)
        everything = buffer.storage.get(torch.arange(args.rows))
        full = tmp / "full.pt"
        results["full_buffer_torch_save"] = _time(
            lambda: atomic_write_bytes(full, lambda f: torch.save(everything.to_dict(), f)), args.repeats)
        results["full_buffer_torch_save"]["bytes"] = _size(full)
        full.unlink()
        from torchrl.checkpoint import Checkpoint

        target = tmp / "torchrl_ckpt"
        results["torchrl_checkpoint"] = _time(lambda: Checkpoint(buffer=buffer).save(target), args.repeats)
        results["torchrl_checkpoint"]["bytes"] = _size(target)
        shutil.rmtree(target)
        n_chunks = 40
        per = args.rows // n_chunks
        for k in range(n_chunks):
            write_buffer_chunk(tmp / f"c{k}.pt", k * per, everything[k * per:(k + 1) * per])

        def rebuild():
            fresh = TensorDictReplayBuffer(storage=LazyTensorStorage(args.rows), batch_size=1024)
            for k in range(n_chunks):
                fresh.extend(read_buffer_chunk(tmp / f"c{k}.pt", k * per, per))

        results["rebuild_from_chunks"] = _time(rebuild, args.repeats)
        results["rebuild_from_chunks"]["bytes"] = sum(_size(tmp / f"c{k}.pt") for k in range(n_chunks))
    report = {
        "benchmark": "bench_checkpoint",
        "command": "python benchmarks/bench_checkpoint.py" + (f" --rows {args.rows}" if args.rows != 1_000_000 else "")
                   + (f" --repeats {args.repeats}" if args.repeats != 3 else ""),
        "rows": args.rows, "n_agents": 3, "repeats": args.repeats,
        "machine": {"platform": platform.platform(), "torch": torch.__version__},
        "note": "measured on a 2-core machine shared with other jobs at the time: times are noisy upper bounds; "
                "sizes are exact",
        "results": results,
    }
    atomic_write_text(args.out, json.dumps(report, indent=2))
    for name, r in results.items():
        print(f"{name:24s} {r['bytes'] / 1e6:9.1f} MB  {r['median_s']:7.3f} s (median of {args.repeats})")


if __name__ == "__main__":
    main()
