"""Give the shipped checkpoints what newer training runs record by themselves: a ``provenance`` entry and, for the
VO, its ``error_model``. Their weights do not change (``model_sha256`` stays).

The shipped checkpoints were trained before provenance existed, over several sessions; their stages are
reconstructed here from the measurements written down when each was shipped (docs/EXPERIMENTS.md), marked
``"reconstructed": true``. The VO's ``init`` entry, the absolute path of the machine it was trained on, becomes the
file name. The VO's error model is measured beforehand on fresh val pairs:

    mapless vo collect --split val --pairs 3000 --seed 0 --out outputs/vo_val
    mapless vo error-model mapless/checkpoints/vo_cpu.pt --data outputs/vo_val --out outputs/vo_cpu_em.pt
    python scripts/ship_metadata.py --error-model-from outputs/vo_cpu_em.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from mapless.checkpoint import save_checkpoint
from mapless.provenance import PROVENANCE_FORMAT, code_version
from mapless.vo.error_model import check_error_model

SHIPPED = Path(__file__).resolve().parent.parent / "mapless" / "checkpoints"
NOTE = "reconstructed at re-export from the measurements recorded when it was shipped (docs/EXPERIMENTS.md)"

VO_STAGES = [
    {"kind": "vo train", "steps": 25_000, "data": {"families": ["apartment"], "split": "train", "pairs": 40_000},
     "init": None, "options": {"encoder": "resnet18", "lr": 1e-4}},
    {"kind": "vo train", "steps": 28_125,
     "data": {"families": ["apartment"], "split": "train", "pairs": 100_000, "collection_seed": 0},
     "init": {"file": "vo_cpu.pt"}, "options": {"lr": "1e-4 to step 18,750, then 2e-5", "bf16": True}},
    {"kind": "vo train", "steps": 15_625,
     "data": {"families": ["apartment"], "split": "train", "pairs": 100_000, "collection_seed": 2},
     "init": {"file": "vo_cpu.pt"},
     "options": {"lr": "2e-5 for two passes, then 5e-6", "bf16": True, "averaged": "the last two epoch ends"}},
    {"kind": "vo train", "steps": 6_100,
     "data": {"families": ["apartment"], "split": "train", "pairs": 100_000, "collection_seed": 3},
     "init": {"file": "vo_cpu.pt"}, "options": {"derotate": True, "lr": 3e-5}},
    {"kind": "vo train", "steps": 2_800,
     "data": {"families": ["apartment"], "split": "train", "pairs": 100_000, "collection_seed": 3},
     "init": {"file": "vo_cpu.pt"}, "options": {"derotate": True, "refine": True, "lr": "5e-5, then 2e-5"}},
]

POLICY_STAGES = [
    {"kind": "policy bc", "steps": 200_000, "data": {"split": "train", "episodes": 10_000}, "init": None,
     "options": {"expert": "planner"}},
    {"kind": "policy dagger", "steps": 450_000, "data": {"split": "train", "episodes": 10_000},
     "init": {"file": "last.pt"}, "options": {"expert": "planner", "beta": "1 to 0"}},
    {"kind": "policy ppo", "steps": 223_000, "data": {"split": "train", "episodes": 10_000},
     "init": {"file": "last.pt"}, "options": {"terminal_reward": "success", "lr": 2.5e-4}},
    {"kind": "policy ppo", "steps": 873_048, "data": {"split": "train", "episodes": 10_000},
     "init": {"file": "last.pt"},
     "options": {"terminal_reward": "spl", "lr": 2.5e-4, "linear_lr_decay": "on for the last stretch",
                 "env_steps_in_all": 1_746_048}},
    {"kind": "policy ppo", "steps": 88_320, "data": {"split": "train", "episodes": 10_000},
     "init": {"file": "policy_cpu.pt"},
     "options": {"terminal_reward": "spl", "lr": 1e-4, "linear_lr_decay": True, "ppo_steps": 4_000_000}},
]


def provenance(stages: list[dict]) -> dict:
    code = {**code_version(), "note": "the code of the re-export; each stage ran an earlier version"}
    return {"format": PROVENANCE_FORMAT, "code": code,
            "stages": [{"preset": "cpu", "seed": 0, **s, "reconstructed": True, "note": NOTE} for s in stages]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--error-model-from", required=True,
                        help="a copy of vo_cpu.pt holding its measured error model")
    args = parser.parse_args()
    measured = torch.load(args.error_model_from, map_location="cpu", weights_only=True)
    vo = torch.load(SHIPPED / "vo_cpu.pt", map_location="cpu", weights_only=True)
    if measured["model_sha256"] != vo["model_sha256"]:
        raise SystemExit(f"{args.error_model_from}: its weights are not the shipped VO's")
    vo["error_model"] = check_error_model(measured["error_model"], args.error_model_from)
    vo["init"] = "vo_cpu.pt"
    vo["provenance"] = provenance(VO_STAGES)
    save_checkpoint(SHIPPED / "vo_cpu.pt", vo)
    policy = torch.load(SHIPPED / "policy_cpu.pt", map_location="cpu", weights_only=True)
    policy["provenance"] = provenance(POLICY_STAGES)
    save_checkpoint(SHIPPED / "policy_cpu.pt", policy)
    print("re-saved", SHIPPED / "vo_cpu.pt", "and", SHIPPED / "policy_cpu.pt")


if __name__ == "__main__":
    main()
