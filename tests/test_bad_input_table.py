"""One table of bad inputs for every ``actor-attn`` subcommand and the public constructors/functions.

Each row: the input -> the exit code (CLI) or exception type (library) -> a regex that the message
must match, naming the problem. Every row also checks that nothing was written or changed: the
folder it runs in (which holds the checkpoint the CLI rows use) is snapshotted before and after.
CLI rows run in-process through :func:`torchrl_actor_attn.cli.main` (fast); two also run as a
subprocess, as a user would.
"""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import torch
from tensordict import TensorDict

from torchrl_actor_attn import (
    ActorAttentionNet,
    AttentionCritic,
    AttentionCriticNet,
    MAACLoss,
    ObservationLayout,
    cooperative_behaviour,
    evaluate,
    make_critic,
    make_policy,
    make_simple_spread_env,
)
from torchrl_actor_attn._validation import ArgumentTypeError
from torchrl_actor_attn.checkpoint import CheckpointError
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.envs import make_env
from torchrl_actor_attn.evaluation.cooperation import wilson_interval
from torchrl_actor_attn.evaluation.statistics import t_quantile
from torchrl_actor_attn.experiments.sweep import Sweep, launch, write_manifest
from torchrl_actor_attn.explain import (
    ExplanationEpisode,
    deletion_curve,
    explain_episode,
    load_episode,
    parse_steps,
    plot_deletion_curves,
    rank_agreement,
)
from torchrl_actor_attn.modules.groups import AgentGroups, AgentGroupSpec
from torchrl_actor_attn.modules.scripted import (
    AssignmentPolicy,
    NearestLandmarkPolicy,
    NoOpPolicy,
    RandomPolicy,
    RankedLandmarkPolicy,
    TargetAgentPolicy,
)
from torchrl_actor_attn.objectives import continuous_sac_loss
from torchrl_actor_attn.pretrained import load_export, load_pretrained
from torchrl_actor_attn.training import TrainConfig, resolve_device
from torchrl_actor_attn.training.restore import load_policy

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

REPO = Path(__file__).resolve().parents[1]
CK = "run/last.pt"  # relative to the folder every row runs in


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """The folder every row runs in: a tiny trained run, a plain file and a corrupt checkpoint."""
    root = tmp_path_factory.mktemp("bad_input")
    argv = ["train", "--episodes", "4", "--num-envs", "1", "--batch-size", "32", "--hidden", "8", "--n-heads", "2",
            "--eval-every", "0", "--progress", "false", "--run-dir", str(root / "run")]
    assert main(argv) == 0
    assert main(["train", "--scenario", "simple_tag", *argv[1:-1], str(root / "tagrun")]) == 0
    (root / "AFILE").write_text("not a folder")
    (root / "junk.pt").write_bytes(b"\x00 not a checkpoint" * 8)
    old = Sweep("old", ["ac-head"], [0], {"episodes": 4, "batch_size": 32}, root=root / "sweeps").validate()
    old.folder.mkdir(parents=True)
    write_manifest(old, None, {"command": "actor-attn sweep --name old ..."})
    return root


def _snapshot(root: Path) -> dict[str, Any]:
    """Every file (size, mtime, content hash) and folder under ``root``."""
    out = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        if path.is_dir():
            out[rel] = "dir"
        else:
            st = path.stat()
            out[rel] = (st.st_size, st.st_mtime_ns, hashlib.sha1(path.read_bytes()).hexdigest())
    return out


# -- the CLI ---------------------------------------------------------------------------------------


@dataclass
class Cli:
    argv: list[str]
    code: int
    message: str  # regex searched in stderr


CLI_CASES = {
    # train
    "train episodes 0": Cli(["train", "--episodes", "0"], 2, r"episodes must be an int in \[1, 1000000000\].*got 0"),
    "train episodes 10^20": Cli(["train", "--episodes", "99999999999999999999"], 2,
                                r"episodes must be an int in \[1, 1000000000\]"),
    "train seed 2^70": Cli(["train", "--seed", str(2**70)], 2, r"seed must be an int in \[0, 4294967295\]"),
    "train several problems": Cli(
        ["train", "--episodes", "40", "--n-heads", "3", "--precision", "float16", "--local-ratio", "2",
         "--batch-size", "1024"], 2,
        r"4 invalid settings:\n  - local_ratio must be in \[0, 1\].*\n  - precision must be one of auto, float32, "
        r"bfloat16, got 'float16'\n  - hidden=128 must be divisible by n_heads=3\n  - batch_size=1024 exceeds"),
    "train unknown variant": Cli(["train", "--variant", "d-head"], 2, r"unknown variant 'd-head'; expected one of ac-head"),
    "train gamma nan": Cli(["train", "--gamma", "nan"], 2, r"gamma must be a finite number, got nan"),
    "train critic clip": Cli(["train", "--critic-grad-clip", "-1"], 2, r"critic_grad_clip .*must be a finite number > 0"),
    "train batch > buffer": Cli(["train", "--num-envs", "1", "--batch-size", "2000", "--buffer-size", "1000"], 2,
                                r"batch_size=2000 is larger than buffer_size=1000"),
    "train run-dir in /proc": Cli(["train", "--episodes", "8", "--num-envs", "1", "--batch-size", "64", "--run-dir", "/proc/nope"], 2,
                                  r"--run-dir '/proc/nope': cannot create it: '/proc' is not writable"),
    "train run-dir a file": Cli(["train", "--episodes", "8", "--num-envs", "1", "--batch-size", "64", "--run-dir", "AFILE"], 2,
                                r"--run-dir 'AFILE' is a file; expected a folder"),
    "train run-dir below a file": Cli(["train", "--episodes", "8", "--num-envs", "1", "--batch-size", "64", "--run-dir", "AFILE/r"], 2,
                                      r"--run-dir 'AFILE/r': cannot create it: 'AFILE' is a file"),
    "train unknown scenario": Cli(["train", "--scenario", "simple_tagg"], 2, r"unknown scenario 'simple_tagg'"),
    "train scenario kwargs not JSON": Cli(["train", "--scenario-kwargs", "{N: 4}"], 2,
                                          r"--scenario-kwargs: expected a JSON object"),
    "train scenario unknown argument": Cli(["train", "--scenario", "simple_tag", "--scenario-kwargs",
                                            '{"num_preys": 2}'], 2, r"simple_tag' takes no argument 'num_preys'"),
    "train one-agent scenario": Cli(["train", "--scenario", "simple", "--episodes", "8", "--num-envs", "1",
                                     "--batch-size", "64"], 2, r"attention needs other agents"),
    "scenes another scenario": Cli(["scenes", "tagrun/last.pt"], 2, r"works on simple_spread runs; .*'simple_tag'"),
    "train resume not a run": Cli(["train", "--resume", "nowhere"], 2, r"'nowhere' is not a run folder"),
    "train resume changes model": Cli(["train", "--resume", "run", "--hidden", "16"], 2,
                                      r"cannot change \['hidden'\] when resuming"),
    "train unparsable int": Cli(["train", "--episodes", "many"], 2, r"--episodes: invalid int value: 'many'"),
    "train bad bool": Cli(["train", "--progress", "maybe"], 2, r"--progress: expected true/false, got 'maybe'"),
    "train device gpu": Cli(["train", "--device", "gpu"], 2,
                            r"device must be 'auto', 'cpu', 'cuda' or 'cuda:K' \(K an int >= 0\), got 'gpu'"),
    # no CUDA: "not available"; with CUDA: "does not exist" (either names the device)
    "train device cuda:99": Cli(["train", "--episodes", "8", "--num-envs", "1", "--batch-size", "64", "--device", "cuda:99"], 2,
                                r"device 'cuda:99' (asked for, but CUDA is not available|does not exist)"),
    # eval
    "eval seed -1": Cli(["eval", CK, "--seed", "-1"], 2, r"--seed must be an int in \[0, 4294967295\].*got -1"),
    "eval episodes 0": Cli(["eval", CK, "--episodes", "0"], 2, r"--episodes must be an int in \[1, "),
    "eval out in /proc": Cli(["eval", CK, "--out", "/proc/x.json"], 2, r"--out '/proc/x.json': cannot write it"),
    "eval out a folder": Cli(["eval", CK, "--out", "run"], 2, r"--out 'run' is a folder; expected a file path"),
    "eval out below a file": Cli(["eval", CK, "--out", "AFILE/x.json"], 2, r"'AFILE' is a file"),
    "eval missing checkpoint": Cli(["eval", "missing.pt"], 2, r"checkpoint 'missing.pt' does not exist"),
    "eval corrupt checkpoint": Cli(["eval", "junk.pt"], 2, r"junk\.pt"),
    "eval no checkpoint arg": Cli(["eval"], 2, r"the following arguments are required: checkpoint"),
    "eval checkpoint and pretrained": Cli(["eval", CK, "--pretrained", "ac-head"], 2,
                                          r"give CHECKPOINT or --pretrained NAME, not both \(got 'run/last.pt'"),
    "eval unknown pretrained": Cli(["eval", "--pretrained", "d-head"], 2,
                                   r"unknown pretrained model 'd-head'; available: ac-head, c-head"),
    "eval pretrained name as checkpoint": Cli(["eval", "ac-head"], 2,
                                              r"checkpoint 'ac-head' does not exist; .*use --pretrained ac-head"),
    "eval pretrained seed -1": Cli(["eval", "--pretrained", "ac-head", "--seed", "-1"], 2, r"--seed must be an int in"),
    "eval pretrained out a folder": Cli(["eval", "--pretrained", "ac-head", "--out", "run"], 2,
                                        r"--out 'run' is a folder; expected a file path"),
    # explain
    "explain seed -1": Cli(["explain", CK, "--seed", "-1"], 2, r"--seed must be an int in \[0, 4294967295\]"),
    "explain bad step": Cli(["explain", CK, "--steps", "abc"], 2, r"bad step 'abc': expected an int >= 1"),
    "explain bad range": Cli(["explain", CK, "--steps", "4-1"], 2, r"bad step range '4-1': expected a-b"),
    "explain step past the end": Cli(["explain", CK, "--steps", "30", "--out", "ex"], 2,
                                     r"steps must be ints in \[1, 25\]"),
    "explain out a file": Cli(["explain", CK, "--out", "AFILE"], 2, r"--out 'AFILE' is a file; expected a folder"),
    "explain missing checkpoint": Cli(["explain", "missing.pt", "--out", "ex"], 2, r"'missing.pt' does not exist"),
    "explain neither": Cli(["explain", "--out", "ex"], 2, r"required: checkpoint \(or --pretrained NAME, one of ac-head"),
    "explain unknown pretrained": Cli(["explain", "--pretrained", "maac", "--out", "ex"], 2,
                                      r"unknown pretrained model 'maac'"),
    "explain pretrained without actor head": Cli(["explain", "--pretrained", "c-head", "--out", "ex"], 2,
                                                 r"explanations need a variant with an actor head"),
    # scenes
    "scenes top 0": Cli(["scenes", CK, "--top", "0"], 2, r"--top must be an int >= 1, got 0"),
    "scenes at-radius 0": Cli(["scenes", CK, "--at-radius", "0"], 2, r"--at-radius must be a finite number > 0"),
    "scenes episodes 0": Cli(["scenes", CK, "--episodes", "0"], 2, r"--episodes must be an int in \[1, "),
    "scenes seed -5": Cli(["scenes", CK, "--seed", "-5"], 2, r"--seed must be an int in \[0, "),
    "scenes out in /proc": Cli(["scenes", CK, "--out", "/proc/s"], 2, r"--out '/proc/s': cannot create it"),
    "scenes both": Cli(["scenes", "junk.pt", "--pretrained", "ac-head"], 2, r"not both \(got 'junk.pt' and --pretrained"),
    "scenes pretrained top 0": Cli(["scenes", "--pretrained", "ac-head", "--top", "0"], 2, r"--top must be an int >= 1"),
    # view
    "view missing file": Cli(["view", "missing.json"], 2, r"EPISODE 'missing.json': no such file"),
    "view not JSON": Cli(["view", "AFILE"], 2, r"AFILE: not a JSON file"),
    "view a checkpoint": Cli(["view", "junk.pt", "--out", "junk.html"], 2, r"junk.pt: not a JSON file"),
    "view out a folder": Cli(["view", "AFILE", "--out", "run"], 2, r"--out 'run' is a folder; expected a file path"),
    "view out onto itself": Cli(["view", "AFILE", "--out", "AFILE"], 2, r"--out 'AFILE' is the episode file itself"),
    "view out in /proc": Cli(["view", "AFILE", "--out", "/proc/v.html"], 2, r"--out '/proc/v.html': cannot write it"),
    # faithfulness
    "faithfulness states 0": Cli(["faithfulness", CK, "--states", "0"], 2, r"--states must be an int >= 1, got 0"),
    "faithfulness random-seed": Cli(["faithfulness", CK, "--random-seed", "-1"], 2, r"--random-seed must be an int in"),
    "faithfulness out in /proc": Cli(["faithfulness", CK, "--out", "/proc/f.json"], 2, r"--out '/proc/f.json': cannot"),
    "faithfulness baseline": Cli(["faithfulness", CK, "--baseline", "median"], 2,
                                 r"--baseline: invalid choice: 'median'"),
    "faithfulness draws 0": Cli(["faithfulness", CK, "--draws", "0"], 2, r"--draws must be an int >= 1, got 0"),
    "faithfulness out a png": Cli(["faithfulness", CK, "--out", "f.png"], 2,
                                  r"--out 'f.png': the deletion-curve plot goes to the same name with .png"),
    "faithfulness neither": Cli(["faithfulness"], 2, r"the following arguments are required: checkpoint"),
    "faithfulness unknown pretrained": Cli(["faithfulness", "--pretrained", "C-HEAD"], 2,
                                           r"unknown pretrained model 'C-HEAD'; available: ac-head, c-head"),
    "faithfulness pretrained out in /proc": Cli(["faithfulness", "--pretrained", "ac-head", "--out", "/proc/f.json"],
                                                2, r"--out '/proc/f.json': cannot write it"),
    # sweep
    "sweep unknown variant": Cli(["sweep", "--name", "s", "--variants", "ac-head", "d-head", "--seeds", "0"], 2,
                                 r"unknown variant 'd-head' in --variants; expected one of ac-head"),
    "sweep empty grid": Cli(["sweep", "--name", "s", "--variants", "--seeds", "0"], 2,
                            r"--variants: expected at least one argument"),
    "sweep jobs 0": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "--jobs", "0"], 2,
                        r"--jobs must be an int >= 1, got 0"),
    "sweep another grid": Cli(["sweep", "--name", "old", "--variants", "c-head", "--seeds", "0", "--episodes", "4",
                               "--num-envs", "1", "--batch-size", "32"], 2,
                              r"sweep 'old' in 'sweeps/old' was made with other settings: variants \['ac-head'\] "
                              r"\(this command: \['c-head'\]\)"),
    "sweep other flags": Cli(["sweep", "--name", "old", "--variants", "ac-head", "--seeds", "0", "--episodes", "8",
                              "--num-envs", "1", "--batch-size", "32"], 2, r"episodes=4 \(this command: 8\)"),
    "sweep unreachable ray": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "--launcher", "ray",
                                  "--ray-address", "127.0.0.1:1"], 2,
                                 r"--ray-address '127.0.0.1:1': cannot reach a Ray cluster there"),
    "sweep ray address, local": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0",
                                     "--ray-address", "auto"], 2, r"--ray-address needs --launcher ray"),
    "sweep seed -1": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "-1"], 2,
                         r"--seeds must be an int in \[0, 4294967295\]"),
    "sweep bad shared flag": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "--gamma", "2"], 2,
                                 r"gamma must be in \(0, 1\], got 2"),
    "sweep bad name": Cli(["sweep", "--name", "../s", "--variants", "ac-head", "--seeds", "0"], 2,
                          r"--name must be a folder name"),
    "sweep root a file": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "--root", "AFILE"], 2,
                             r"cannot create it: 'AFILE' is a file"),
    "sweep adopt not a run": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "--adopt", "AFILE"],
                                 2, r"--adopt 'AFILE' is not a run folder \(no readable config.json"),
    "sweep adopt other settings": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "--episodes",
                                       "4", "--num-envs", "1", "--batch-size", "32", "--adopt", "run"], 2,
                                      r"--adopt 'run' was trained with other settings: .*hidden=8 \(sweep: 128\)"),
    "sweep max-runs -1": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "--max-runs", "-1"], 2,
                             r"--max-runs must be an int >= 0, got -1"),
    "sweep restore not evidence": Cli(["sweep", "--name", "s", "--variants", "ac-head", "--seeds", "0", "--restore",
                                       "run"], 2, r"--restore 'run' is not a sweep's evidence \(the --out folder"),
    # report
    "report not a sweep": Cli(["report", "run"], 2, r"'run' is not a sweep folder \(no sweep.json\)"),
    "report episodes 0": Cli(["report", "sweeps/old", "--episodes", "0"], 2, r"--episodes must be an int in \[1, "),
    "report out a file": Cli(["report", "sweeps/old", "--out", "AFILE"], 2, r"--out 'AFILE' is a file"),
    # cooperate
    "cooperate no policy": Cli(["cooperate"], 2, r"give either a CHECKPOINT, --pretrained NAME or --scripted NAME"),
    "cooperate pretrained and scripted": Cli(["cooperate", "--pretrained", "ac-head", "--scripted", "nearest"], 2,
                                             r"give either a CHECKPOINT, --pretrained NAME or --scripted NAME"),
    "cooperate unknown pretrained": Cli(["cooperate", "--pretrained", "d-head"], 2,
                                        r"unknown pretrained model 'd-head'; available: ac-head, c-head"),
    "cooperate two policies": Cli(["cooperate", CK, "--scripted", "nearest"], 2,
                                  r"give either a CHECKPOINT, --pretrained NAME or --scripted NAME"),
    "cooperate unknown scripted": Cli(["cooperate", "--scripted", "smart"], 2, r"--scripted: invalid choice: 'smart'"),
    "cooperate episodes 0": Cli(["cooperate", CK, "--episodes", "0"], 2, r"--episodes must be an int in \[1, "),
    "cooperate seed -1": Cli(["cooperate", CK, "--seeds", "-1"], 2, r"--seeds must be an int in \[0, 4294967295\]"),
    "cooperate last seed too big": Cli(["cooperate", CK, "--seeds", "4294967295", "--episodes", "2"], 2,
                                       r"the last episode's seed must be an int in \[0, 4294967295\].*got 4294967296"),
    "cooperate seeds overlap": Cli(["cooperate", CK, "--seeds", "0", "50"], 2,
                                   r"--seeds 0 and 50 overlap with --episodes 100: the episodes with seeds 50\.\.99"),
    "cooperate target twice": Cli(["cooperate", CK, "--targets", "0", "0"], 2, r"--targets lists an agent twice"),
    "cooperate target -1": Cli(["cooperate", CK, "--targets", "-1"], 2, r"--targets must be an int >= 0, got -1"),
    "cooperate target 3": Cli(["cooperate", CK, "--targets", "3", "--out", "c.json"], 2,
                              r"--targets must be agents of the env, in \[0, 2\], got 3"),
    "cooperate spacing 0": Cli(["cooperate", CK, "--landmark-spacing", "0"], 2,
                               r"--landmark-spacing must be a finite number > 0"),
    "cooperate at-radius nan": Cli(["cooperate", CK, "--at-radius", "nan"], 2, r"--at-radius must be a finite number > 0"),
    "cooperate out .md": Cli(["cooperate", CK, "--out", "t.md"], 2, r"the markdown table goes beside the JSON as \.md"),
    "cooperate out in /proc": Cli(["cooperate", "--scripted", "noop", "--out", "/proc/c.json"], 2,
                                  r"--out '/proc/c.json': cannot write it"),
    "cooperate missing checkpoint": Cli(["cooperate", "missing.pt", "--out", "c.json"], 2, r"'missing.pt' does not exist"),
    # no subcommand
    "no subcommand": Cli([], 2, r"the following arguments are required: command"),
}


@pytest.mark.parametrize("case", CLI_CASES.values(), ids=CLI_CASES.keys())
def test_cli_bad_input(root, monkeypatch, capsys, case: Cli):
    monkeypatch.chdir(root)  # relative paths and the default output folders land in root
    before = _snapshot(root)
    try:
        code = main(case.argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    captured = capsys.readouterr()
    assert code == case.code
    assert re.search(case.message, captured.err), captured.err
    assert "Traceback" not in captured.err and captured.out == ""
    assert _snapshot(root) == before


@pytest.mark.parametrize("argv, message", [
    (["eval", CK, "--seed", "-1"], r"^actor-attn eval: error: --seed must be an int in \[0, 4294967295\]"),
    (["train", "--episodes", "40", "--n-heads", "3", "--batch-size", "1024"],
     r"^actor-attn train: error: 2 invalid settings:\n"),
], ids=["eval seed -1", "train two problems"])
def test_cli_bad_input_as_a_command(root, argv, message):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    before = _snapshot(root)
    result = subprocess.run([sys.executable, "-m", "torchrl_actor_attn.cli", *argv], cwd=root, env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert re.search(message, result.stderr) and "Traceback" not in result.stderr, result.stderr
    assert result.stdout == ""
    assert _snapshot(root) == before


# -- the library -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ctx(root):
    """What the library rows call into: an env, a small policy and critic, a loss, a batch."""
    env = make_simple_spread_env(seed=0)
    policy = make_policy(env, "ac-head", hidden=8)
    critic = AttentionCritic(3, 18, 5, hidden=8, n_heads=2)
    obs = torch.randn(6, 3, 18)
    batch = TensorDict({
        ("agent", "observation"): obs,
        ("agent", "action"): torch.randint(5, (6, 3)),
        ("next", "agent", "observation"): obs.clone(),
        ("next", "agent", "reward"): torch.randn(6, 3, 1),
        ("next", "agent", "done"): torch.zeros(6, 3, 1, dtype=torch.bool),
        ("next", "agent", "terminated"): torch.zeros(6, 3, 1, dtype=torch.bool),
        ("next", "agent", "truncated"): torch.zeros(6, 3, 1, dtype=torch.bool),
    }, [6])
    return {"env": env, "policy": policy, "critic": critic, "batch": batch, "root": root, "tag": make_env("simple_tag"),
            "loss": MAACLoss(make_policy(env, "ac-head", hidden=8), critic)}


def _continuous_tag():
    return make_env("simple_tag", continuous_actions=True)


def _nan_at(agent: int, shape=(4, 3, 18)) -> torch.Tensor:
    x = torch.randn(*shape)
    x[..., agent, 0] = float("nan")
    return x


def _without(batch: TensorDict, key) -> TensorDict:
    batch = batch.clone()
    del batch[key]
    return batch


def _with_nan_next(batch: TensorDict) -> TensorDict:
    batch = batch.clone()
    batch["next", "agent", "observation"][2, 1, 4] = float("inf")
    return batch


@dataclass
class Lib:
    call: Callable[[dict], Any]
    error: type[BaseException]
    message: str  # regex matched against str(exception)


LIB_CASES = {
    # envs
    "env one agent": Lib(lambda c: make_simple_spread_env(n_agents=1), ValueError,
                         r"n_agents must be an int in \[2, 10\].*got 1"),
    "env max_cycles 0": Lib(lambda c: make_simple_spread_env(max_cycles=0), ValueError, r"max_cycles must be an int >= 1"),
    "env local_ratio 2": Lib(lambda c: make_simple_spread_env(local_ratio=2), ValueError, r"local_ratio must be in \[0, 1\]"),
    "env seed -1": Lib(lambda c: make_simple_spread_env(seed=-1), ValueError, r"seed must be an int in \[0, 4294967295\].*got -1"),
    "env n_agents str": Lib(lambda c: make_simple_spread_env(n_agents="3"), ArgumentTypeError,
                            r"n_agents must be an int .*got '3' \(str\)"),
    "layout n_agents 0": Lib(lambda c: ObservationLayout(0), ValueError, r"n_agents must be an int >= 1, got 0"),
    "layout dim_c float": Lib(lambda c: ObservationLayout(3, dim_c=2.0), ArgumentTypeError,
                              r"dim_c must be an int >= 0, got 2\.0 \(float\)"),
    # modules
    "make_policy variant": Lib(lambda c: make_policy(c["env"], "maac"), ValueError, r"unknown variant 'maac'"),
    "make_policy no env": Lib(lambda c: make_policy(object()), TypeError, r"group_map"),
    "make_policy unknown group": Lib(lambda c: make_policy(c["env"], group="robots"), ValueError,
                                     r"unknown group 'robots'"),
    "MAACLoss continuous critic": Lib(lambda c: MAACLoss(make_policy(_continuous_tag(), hidden=8),
                                                         make_critic(_continuous_tag(), hidden=8, n_heads=2)),
                                      ValueError, r"critic is for continuous actions.*continuous_sac_loss"),
    "continuous_sac_loss discrete env": Lib(lambda c: continuous_sac_loss(c["env"], c["policy"], c["critic"]), ValueError,
                                            r"needs continuous actions"),
    "make_env unknown argument": Lib(lambda c: make_env("simple_tag", num_preys=2), ValueError,
                                     r"takes no argument 'num_preys'"),
    "make_env continuous not bool": Lib(lambda c: make_env("simple_tag", continuous_actions=1), TypeError,
                                        r"continuous_actions must be a bool"),
    "cross-group spec": Lib(lambda c: AgentGroups({"a": AgentGroupSpec(1, 4, 5)}), ValueError,
                            r"hold 1 agent: attention needs other agents"),
    "loss mixed groups": Lib(lambda c: MAACLoss(make_policy(c["tag"], group="adversary", hidden=8),
                                                make_critic(c["tag"], hidden=8, n_heads=2)), ValueError,
                             r"the actor must span the same groups"),
    "make_critic heads": Lib(lambda c: make_critic(c["env"], "ac-head", hidden=10, n_heads=4), ValueError,
                             r"hidden=10 is not divisible by n_heads=4"),
    "actor n_agents 1": Lib(lambda c: ActorAttentionNet(1, 18, 5), ValueError, r"n_agents must be an int >= 2"),
    "actor hidden 0": Lib(lambda c: ActorAttentionNet(3, 18, 5, hidden=0), ValueError, r"hidden must be an int >= 1, got 0"),
    "actor share without head": Lib(lambda c: ActorAttentionNet(3, 18, 5, head=False, share_head=True), ValueError,
                                    r"share_encoder/share_head/uniform/attention need the attention head"),
    "actor obs width": Lib(lambda c: ActorAttentionNet(3, 18, 5, hidden=8)(torch.randn(4, 3, 17)), ValueError,
                           r"observation must have shape \[\*batch, n_agents=3, 18\], got \(4, 3, 17\)"),
    "actor int obs": Lib(lambda c: ActorAttentionNet(3, 18, 5, hidden=8)(torch.ones(4, 3, 18, dtype=torch.long)),
                         TypeError, r"observation must be a floating-point tensor, got dtype torch.int64"),
    "actor nan obs": Lib(lambda c: ActorAttentionNet(3, 18, 5, hidden=8)(_nan_at(1)), ValueError,
                         r"^observation of agent 1 is not finite"),
    "actor others shape": Lib(lambda c: ActorAttentionNet(3, 18, 5, hidden=8)(torch.randn(4, 3, 18), torch.randn(4, 3, 18)),
                              ValueError, r"others must have shape \[\*batch, n_agents, n_agents, obs_dim\]"),
    "policy nan obs": Lib(lambda c: c["policy"](TensorDict({("agent", "observation"): _nan_at(2, (3, 18))}, [])),
                          ValueError, r"observation of agent 2 is not finite"),
    "critic heads": Lib(lambda c: AttentionCriticNet(3, 18, 5, hidden=10, n_heads=4), ValueError,
                        r"hidden=10 is not divisible by n_heads=4"),
    "critic action range": Lib(lambda c: AttentionCriticNet(3, 18, 5, hidden=8, n_heads=2)(
        torch.randn(4, 3, 18), torch.full((4, 3), 5)), ValueError, r"action holds indices outside \[0, 5\)"),
    "critic float action": Lib(lambda c: AttentionCriticNet(3, 18, 5, hidden=8, n_heads=2)(
        torch.randn(4, 3, 18), torch.rand(4, 3)), TypeError, r"action must hold integer action indices"),
    "critic inf obs": Lib(lambda c: AttentionCriticNet(3, 18, 5, hidden=8, n_heads=2)(
        _nan_at(0), torch.zeros(4, 3, dtype=torch.long)), ValueError, r"observation of agent 0 is not finite"),
    # objectives
    "loss q nets 3": Lib(lambda c: MAACLoss(c["policy"], c["critic"], num_qvalue_nets=3), ValueError,
                         r"num_qvalue_nets must be 1 or 2, got 3"),
    "loss actor form": Lib(lambda c: MAACLoss(c["policy"], c["critic"], actor_loss_form="mean"), ValueError,
                           r"actor_loss_form must be one of .*got 'mean'"),
    "loss missing reward": Lib(lambda c: c["loss"](_without(c["batch"], ("next", "agent", "reward"))), ValueError,
                               r"\('next', 'agent', 'reward'\)"),
    "loss inf next obs": Lib(lambda c: c["loss"](_with_nan_next(c["batch"])), ValueError,
                             r"observation of agent 1 is not finite"),
    # training config
    "config episodes 0": Lib(lambda c: TrainConfig(episodes=0).validate(), ValueError, r"^episodes must be an int in \[1, "),
    "config seed 2^70": Lib(lambda c: TrainConfig(seed=2**70).validate(), ValueError,
                            r"^seed must be an int in \[0, 4294967295\]"),
    "config two problems": Lib(lambda c: TrainConfig(variant="x", n_heads=3).validate(), ValueError,
                               r"^2 invalid settings:\n  - unknown variant 'x'.*\n  - hidden=128 must be divisible"),
    "config device gpu": Lib(lambda c: TrainConfig(device="gpu").validate(), ValueError,
                             r"^device must be 'auto', 'cpu', 'cuda' or 'cuda:K'.*got 'gpu'"),
    "config device int": Lib(lambda c: TrainConfig(device=0).validate(), TypeError,
                             r"^device must be a str \('auto', 'cpu', 'cuda' or 'cuda:K'\), got 0 \(int\)"),
    "resolve_device cuda:99": Lib(lambda c: resolve_device("cuda:99"), ValueError,
                                  r"device 'cuda:99' (asked for, but CUDA is not available|does not exist)"),
    "config str episodes": Lib(lambda c: TrainConfig(episodes="10").validate(), ValueError,
                               r"^episodes must be an int .*got '10' \(str\)"),
    # evaluation and explanation
    "evaluate episodes 0": Lib(lambda c: evaluate(c["policy"], c["env"], episodes=0), ValueError,
                               r"episodes must be an int >= 1, got 0"),
    "evaluate seed -1": Lib(lambda c: evaluate(c["policy"], c["env"], episodes=1, seed=-1), ValueError,
                            r"seed must be an int in \[0, 4294967295\].*got -1"),
    "evaluate not callable": Lib(lambda c: evaluate(object()), TypeError, r"policy must be callable"),
    "explain seed -1": Lib(lambda c: explain_episode(c["policy"], c["env"], seed=-1), ValueError,
                           r"seed must be an int in \[0, 4294967295\].*got -1"),
    "explain not a policy": Lib(lambda c: explain_episode(None, c["env"]), TypeError,
                                r"policy must be a callable TensorDict module"),
    "load_episode corrupt": Lib(lambda c: load_episode(c["root"] / "AFILE"), ValueError, r"AFILE: not a JSON file"),
    "ExplanationEpisode.from_dict no attention": Lib(
        lambda c: ExplanationEpisode.from_dict({"agent_pos": [[[0, 0]]], "landmark_pos": [[0, 0]]}), ValueError,
        r"^the episode has no 'actor_attention'$"),
    "ExplanationEpisode.from_dict a list": Lib(lambda c: ExplanationEpisode.from_dict([1]), TypeError,
                                               r"an episode must be a dict"),
    "parse_steps word": Lib(lambda c: parse_steps("abc"), ValueError, r"^bad step 'abc': expected an int >= 1$"),
    "rank_agreement draws 0": Lib(lambda c: rank_agreement(c["policy"], states=torch.randn(4, 3, 18), draws=0),
                                  ValueError, r"^draws must be an int >= 1, got 0"),
    "rank_agreement two agents": Lib(lambda c: rank_agreement(ActorAttentionNet(2, 12, 5, hidden=8),
                                                              states=torch.randn(4, 2, 12)),
                                     ValueError, r"rank agreement ranks the other agents: needs >= 3 agents, got 2"),
    "deletion_curve block 0": Lib(lambda c: deletion_curve(c["policy"], states=torch.randn(4, 3, 18), block=0),
                                  ValueError, r"^block must be an int >= 1, got 0"),
    "plot_deletion_curves empty": Lib(lambda c: plot_deletion_curves({}, c["root"] / "d.png"), ValueError,
                                      r"curves must be a non-empty dict"),
    # scripted policies
    "random n_actions 0": Lib(lambda c: RandomPolicy(n_actions=0), ValueError, r"n_actions must be a positive int"),
    "nearest dt 0": Lib(lambda c: NearestLandmarkPolicy(dt=0), ValueError, r"dt must be a finite number > 0"),
    "assignment brute force": Lib(lambda c: AssignmentPolicy(brute_force_max=0), ValueError,
                                  r"brute_force_max must be a positive int"),
    "noop wrong obs": Lib(lambda c: NoOpPolicy()(TensorDict({("agent", "observation"): torch.ones(3, 18, dtype=torch.long)}, [])),
                          TypeError, r"NoOpPolicy: observation must be floating point"),
    "target agent -1": Lib(lambda c: TargetAgentPolicy(c["policy"], NoOpPolicy(), target_agent=-1), ValueError,
                           r"target_agent must be a non-negative int"),
    # cooperation (Tables III/IV)
    "cooperate target 3": Lib(lambda c: cooperative_behaviour(NoOpPolicy(), target_agent=3, env=c["env"]), ValueError,
                              r"target_agent must be an int in \[0, 2\], got 3"),
    "cooperate target str": Lib(lambda c: cooperative_behaviour(NoOpPolicy(), target_agent="0"), TypeError,
                                r"target_agent must be an int, got '0'"),
    "cooperate spacing -1": Lib(lambda c: cooperative_behaviour(NoOpPolicy(), target_agent=0, landmark_spacing=-1),
                                ValueError, r"landmark_spacing must be a finite number > 0, got -1"),
    "cooperate spacing impossible": Lib(lambda c: cooperative_behaviour(NoOpPolicy(), target_agent=0, env=c["env"],
                                                                        landmark_spacing=5.0, episodes=1),
                                        ValueError, r"no layout of 3 landmarks .*landmark_spacing=5\.0"),
    "cooperate batched env": Lib(lambda c: cooperative_behaviour(NoOpPolicy(), target_agent=0,
                                                                 env=make_simple_spread_env(num_envs=2)),
                                 TypeError, r"env must be a SimpleSpreadEnv .*got BatchedSimpleSpreadEnv"),
    "cooperate episodes 0": Lib(lambda c: cooperative_behaviour(NoOpPolicy(), target_agent=0, episodes=0), ValueError,
                                r"episodes must be an int >= 1, got 0"),
    "cooperate wrong action key": Lib(lambda c: cooperative_behaviour(NoOpPolicy(out_key=("agent", "act")), target_agent=0,
                                                                      env=c["env"]),
                                      ValueError, r"policy writes \[\('agent', 'act'\)\] but the env .*expects"),
    "ranked rank -1": Lib(lambda c: RankedLandmarkPolicy(rank=-1), ValueError, r"rank must be a non-negative int"),
    "wilson successes > trials": Lib(lambda c: wilson_interval(3, 2), ValueError, r"successes=3 exceeds trials=2"),
    # checkpoints
    "load_policy missing": Lib(lambda c: load_policy(c["root"] / "missing.pt"), CheckpointError, r"does not exist"),
    "load_policy junk": Lib(lambda c: load_policy(c["root"] / "junk.pt"), CheckpointError, r"junk\.pt"),
    # pretrained models
    "load_pretrained unknown": Lib(lambda c: load_pretrained("d-head"), ValueError,
                                   r"^unknown pretrained model 'd-head'; available: ac-head, c-head$"),
    "load_pretrained path": Lib(lambda c: load_pretrained("run/last.pt"), ValueError, r"unknown pretrained model 'run/last.pt'"),
    "load_pretrained not a str": Lib(lambda c: load_pretrained(3), TypeError,
                                     r"pretrained model name must be a str, got 3 \(int\)"),
    "load_pretrained 4-agent env": Lib(lambda c: load_pretrained("ac-head", env=make_simple_spread_env(n_agents=4)),
                                       ValueError, r"was trained with n_agents=3; the env has 4 agents"),
    "load_pretrained not an env": Lib(lambda c: load_pretrained("ac-head", env=object()), TypeError, r"group_map"),
    "load_export junk": Lib(lambda c: load_export(c["root"] / "junk.pt"), CheckpointError,
                            r"junk\.pt' is corrupt or unsafe to load"),
    "load_export a checkpoint": Lib(lambda c: load_export(c["root"] / CK), CheckpointError, r"is not a pretrained export"),
    "load_export missing": Lib(lambda c: load_export(c["root"] / "missing.pt"), CheckpointError, r"missing\.pt' cannot be read"),
    # sweeps and their reports
    "sweep empty grid": Lib(lambda c: Sweep("s", [], [0]).validate(), ValueError, r"^empty grid: 0 variants x 1 seeds"),
    "sweep repeated seed": Lib(lambda c: Sweep("s", ["ac-head"], [1, 1]).validate(), ValueError,
                               r"--seeds lists 1 more than once"),
    "sweep sets the seed": Lib(lambda c: Sweep("s", ["ac-head"], [0], {"seed": 2}).validate(), ValueError,
                               r"the sweep sets \['seed'\] per run"),
    "sweep jobs 0": Lib(lambda c: launch(Sweep("s", ["ac-head"], [0]), jobs=0), ValueError,
                        r"--jobs must be an int >= 1, got 0"),
    "sweep launcher": Lib(lambda c: launch(Sweep("s", ["ac-head"], [0]), launcher="slurm"), ValueError,
                          r"launcher must be one of local, ray, got 'slurm'"),
    "t quantile df 0": Lib(lambda c: t_quantile(0), ValueError, r"df must be >= 1, got 0"),
    "load_policy device tpu": Lib(lambda c: load_policy(c["root"] / CK, device="tpu"), ValueError,
                                  r"device must be 'auto', 'cpu', 'cuda' or 'cuda:K'.*got 'tpu'"),
}


@pytest.mark.parametrize("case", LIB_CASES.values(), ids=LIB_CASES.keys())
def test_library_bad_input(ctx, monkeypatch, case: Lib):
    root = ctx["root"]
    monkeypatch.chdir(root)
    before = _snapshot(root)
    with pytest.raises(case.error, match=case.message):
        case.call(ctx)
    assert _snapshot(root) == before


def test_the_table_covers_every_subcommand_and_is_large():
    commands = {case.argv[0] for case in CLI_CASES.values() if case.argv}
    assert commands == {"train", "eval", "explain", "scenes", "faithfulness", "cooperate", "sweep", "report", "view"}
    assert len(CLI_CASES) + len(LIB_CASES) >= 40
