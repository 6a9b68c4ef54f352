"""VO pair data: collection writes consistent, deterministic shards and manifests, resumes after a kill to the same
bytes, reading yields every pair once per epoch across DataLoader workers and ranks, damaged or mismatched data
raises PairDataError naming the file, stored egomotion equals a replay of the env, the stream renders only kept
frames yet yields the pairs of rendering every step, compression is lossless, older collections are refused for
resuming but read for training, online pairs are valid and differ across workers, and the kept fraction of steps
matches the config."""

from __future__ import annotations

import contextlib
import itertools
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from mapless.config import CPU, PAPER, TINY
from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.sim.renderer import Renderer, gl_context
from mapless.task.env import PointNavEnv
from mapless.task.oracles import HeuristicPlanner
from mapless.vo import pairs as vo_pairs
from mapless.vo import shards
from mapless.vo.datasets import InMemoryPairs, OnlinePairDataset, PairShardDataset, online_loader, shuffle_buffer
from mapless.vo.pairs import PairDataError
from mapless.vo.shards import collect
from mapless.vo.model import stack_pair

SEED = 3
PAIRS = 50
"""Three TINY shards of 20, 20 and 10 pairs."""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pairs")
    collect(root, "train", PAIRS, TINY, seed=SEED, workers=0, progress=False)
    return root


def _copy(root: Path, tmp_path: Path) -> Path:
    shutil.copytree(root, tmp_path / "copy")
    return tmp_path / "copy"


def _manifest(root: Path) -> dict:
    return json.loads((root / "train" / "manifest.json").read_text())


def _keys(ds) -> list[str]:
    return [s["key"] for s in ds]


def test_collect_writes_shards_and_a_manifest_whose_counts_add_up(dataset):
    m = _manifest(dataset)
    directory = dataset / "train"
    assert m["complete"] and m["seed"] == SEED and m["split"] == "train"
    assert [e["pairs"] for e in m["shards"]] == [20, 20, 10]
    assert sorted(p.name for p in directory.glob("shard-*")) == [e["name"] for e in m["shards"]]
    for e in m["shards"]:
        path = directory / e["name"]
        assert sum(e["counts"].values()) == e["pairs"] <= e["steps"]
        assert e["bytes"] == path.stat().st_size < shards.shard_bytes(TINY, e["pairs"])  # depth gzipped
        assert e["sha256"] == shards._sha256(path)
    totals = m["totals"]
    assert totals["pairs"] == PAIRS == sum(totals["counts"].values())
    for name in vo_pairs.ACTION_NAMES.values():
        assert totals["counts"][name] == sum(e["counts"][name] for e in m["shards"])
    assert totals["bytes"] == sum(e["bytes"] for e in m["shards"])
    assert m["config"] == json.loads(json.dumps(TINY.to_dict()))
    assert m["stream_version"] == shards.STREAM_VERSION and m["layout"]["compression"] == "depth"
    records = list(shards.read_shard(directory, m["shards"][0], m["layout"]))
    counts = {n: sum(vo_pairs.ACTION_NAMES[r.action] == n for r in records) for n in vo_pairs.ACTION_NAMES.values()}
    assert counts == m["shards"][0]["counts"]


def test_storage_numbers_in_the_docstring_are_the_formula():
    assert shards.bytes_per_pair(TINY) == 46_080
    assert shards.bytes_per_pair(CPU) == 148_480
    assert shards.bytes_per_pair(PAPER) == 2_309_120
    rows = {r["preset"]: r for r in shards.storage_table()}
    assert rows["cpu"]["gb_per_million_pairs"] == pytest.approx(148.48)
    assert round(rows["paper"]["shard_mb"]) == 577


def test_shards_are_deterministic_and_the_same_from_worker_processes(dataset, tmp_path):
    m = collect(tmp_path, "train", PAIRS, TINY, seed=SEED, workers=2, progress=False)
    assert [e["sha256"] for e in m["shards"]] == [e["sha256"] for e in _manifest(dataset)["shards"]]
    again = collect(tmp_path, "train", PAIRS, TINY, seed=SEED, workers=2, progress=False)  # complete: no work
    assert again["shards"] == m["shards"]
    other = collect(tmp_path / "other", "train", 20, TINY, seed=SEED + 1, workers=0, progress=False)
    assert other["shards"][0]["sha256"] != m["shards"][0]["sha256"]


def test_resume_after_simulated_kills_rebuilds_the_same_dataset(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    directory = root / "train"
    reference = _manifest(dataset)
    m = _manifest(root)
    m["shards"] = m["shards"][:2]  # died between the rename of shard 2 and the manifest update
    (directory / "manifest.json").write_text(json.dumps(m))
    (directory / "shard-00001.tar").unlink()  # a listed shard lost
    (directory / "shard-00002.tar").write_bytes(b"partial")  # unlisted and damaged
    (directory / ".mapless-tmp-shard-00003-x1y2.tar").write_bytes(b"half a shard")  # a worker killed mid-write
    resumed = collect(root, "train", PAIRS, TINY, seed=SEED, workers=0, progress=False)
    assert [e["sha256"] for e in resumed["shards"]] == [e["sha256"] for e in reference["shards"]]
    assert resumed["totals"] == reference["totals"]
    assert not list(directory.glob(".mapless-tmp-*"))
    keys = _keys(PairShardDataset(root, "train", shuffle_buffer=0))
    assert len(keys) == len(set(keys)) == PAIRS


def test_resume_after_a_real_kill_and_growing_the_collection(dataset, tmp_path):
    script = (f"from mapless.config import TINY; from mapless.vo.data import collect; "
              f"collect({str(tmp_path)!r}, 'train', {PAIRS}, TINY, seed={SEED}, workers=0, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", script])
    manifest = tmp_path / "train" / "manifest.json"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if manifest.exists() and json.loads(manifest.read_text())["shards"]:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    resumed = collect(tmp_path, "train", PAIRS, TINY, seed=SEED, workers=0, progress=False)
    assert [e["sha256"] for e in resumed["shards"]] == [e["sha256"] for e in _manifest(dataset)["shards"]]
    grown = collect(tmp_path, "train", PAIRS + 15, TINY, seed=SEED, workers=0, progress=False)
    assert [e["pairs"] for e in grown["shards"]] == [20, 20, 20, 5]
    assert [e["sha256"] for e in grown["shards"][:2]] == [e["sha256"] for e in resumed["shards"][:2]]
    full = collect(tmp_path / "fresh", "train", PAIRS + 15, TINY, seed=SEED, workers=0, progress=False)
    assert [e["sha256"] for e in grown["shards"]] == [e["sha256"] for e in full["shards"]]


def test_corrupt_and_truncated_shards_raise_naming_the_file(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    shard = root / "train" / "shard-00001.tar"
    raw = bytearray(shard.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    shard.write_bytes(bytes(raw))
    ds = PairShardDataset(root, "train", shuffle_buffer=0)
    with pytest.raises(PairDataError, match=f"{shard}.*sha256"):
        _keys(ds)
    with pytest.raises(PairDataError, match=str(shard)):
        InMemoryPairs(root, "train")
    shard.write_bytes(bytes(raw[: len(raw) // 3]))
    with pytest.raises(PairDataError, match=f"{shard}.*truncated"):
        PairShardDataset(root, "train")
    shard.unlink()
    with pytest.raises(PairDataError, match=str(shard)):
        PairShardDataset(root, "train")
    manifest = root / "train" / "manifest.json"
    manifest.write_text("{not json")
    with pytest.raises(PairDataError, match=str(manifest)):
        PairShardDataset(root, "train")


def test_a_manifest_of_another_config_seed_or_size_is_refused(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    manifest = root / "train" / "manifest.json"
    wider = replace(TINY, camera=replace(TINY.camera, width=72))
    sparser = replace(TINY, vo_data=replace(TINY.vo_data, fraction_train=0.5))
    for config in (wider, sparser):
        with pytest.raises(PairDataError, match=f"{manifest}.*another config"):
            collect(root, "train", PAIRS, config, seed=SEED, workers=0, progress=False)
        with pytest.raises(PairDataError, match=str(manifest)):
            PairShardDataset(root, "train", config=config)
    with pytest.raises(PairDataError, match=f"{manifest}.*seed"):
        collect(root, "train", PAIRS, TINY, seed=SEED + 1, workers=0, progress=False)
    with pytest.raises(PairDataError, match=str(manifest)):
        collect(root, "train", PAIRS - 1, TINY, seed=SEED, workers=0, progress=False)
    other_model = replace(TINY, name="other", vo=replace(TINY.vo, fc_width=32))
    assert PairShardDataset(root, "train", config=other_model).num_pairs == PAIRS
    unfinished = json.loads(manifest.read_text())
    unfinished["shards"] = unfinished["shards"][:1]
    manifest.write_text(json.dumps(unfinished))
    with pytest.raises(PairDataError, match=f"{manifest}.*unfinished"):
        PairShardDataset(root, "train")


def test_compression_is_lossless_and_format_1_datasets_still_read(dataset, tmp_path):
    reference = InMemoryPairs(dataset, "train")  # the default: depth gzipped
    sizes = {"depth": _manifest(dataset)["shards"][0]["bytes"]}
    for compression in ("none", "all"):
        config = replace(TINY, vo_data=replace(TINY.vo_data, compression=compression))
        m = collect(tmp_path / compression, "train", 20, config, seed=SEED, workers=0, progress=False)
        sizes[compression] = m["shards"][0]["bytes"]
        got = InMemoryPairs(tmp_path / compression, "train", config=TINY)  # compression is storage: TINY matches
        for field in ("rgb_t", "rgb_t1", "depth_t", "depth_t1", "action", "egomotion"):
            assert torch.equal(getattr(got, field), getattr(reference, field)[:20]), (compression, field)
        assert got.keys == reference.keys[:20]
    assert sizes["none"] == shards.shard_bytes(TINY, 20) > sizes["depth"] > sizes["all"]
    # A format 1 manifest, as mapless wrote it before compression and stream versions existed.
    directory = tmp_path / "none" / "train"
    old = _manifest(tmp_path / "none")
    old["version"] = 1
    del old["stream_version"], old["config"]["vo_data"]["compression"], old["layout"]["compression"]
    old["layout"]["members"] = ["rgb_t", "depth_t", "rgb_t1", "depth_t1", "json"]
    old["layout"]["bytes_per_pair"] = old["layout"].pop("uncompressed_bytes_per_pair")
    (directory / "manifest.json").write_text(json.dumps(old))
    got = InMemoryPairs(tmp_path / "none", "train", config=TINY)
    assert torch.equal(got.depth_t1, reference.depth_t1[:20]) and got.keys == reference.keys[:20]
    assert _keys(PairShardDataset(tmp_path / "none", "train", config=TINY, shuffle_buffer=0)) == reference.keys[:20]
    with pytest.raises(PairDataError, match=r"member k\.depth_t\.npy\.gz is not valid gzip"):
        shards._gunzip(b"not gzip", directory / "s.tar", "k.depth_t.npy.gz")


def test_resuming_a_collection_of_another_stream_version_or_compression_is_refused(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    directory = root / "train"
    manifest = directory / "manifest.json"
    partial = _manifest(dataset)
    partial["shards"] = partial["shards"][:2]
    del partial["stream_version"]  # written by stream version 1
    manifest.write_text(json.dumps(partial))
    written = manifest.read_bytes()
    version = rf"{re.escape(str(directory))}: .*stream version 1 .*stream version {shards.STREAM_VERSION}"
    with pytest.raises(PairDataError, match=version):
        collect(root, "train", PAIRS, TINY, seed=SEED, workers=0, progress=False)
    assert manifest.read_bytes() == written and len(list(directory.glob("shard-*"))) == 3
    complete = _manifest(dataset)
    del complete["stream_version"]
    manifest.write_text(json.dumps(complete))
    assert collect(root, "train", PAIRS, TINY, seed=SEED, workers=0, progress=False)["complete"]  # nothing to add
    with pytest.raises(PairDataError, match=version):  # growing it would mix
        collect(root, "train", PAIRS + 1, TINY, seed=SEED, workers=0, progress=False)
    partial = _manifest(dataset)
    partial["shards"] = partial["shards"][:2]
    manifest.write_text(json.dumps(partial))
    raw = replace(TINY, vo_data=replace(TINY.vo_data, compression="none"))
    with pytest.raises(PairDataError, match=rf"{re.escape(str(directory))}: .*compression 'depth', asked for 'none'"):
        collect(root, "train", PAIRS, raw, seed=SEED, workers=0, progress=False)


def test_every_pair_once_per_epoch_across_dataloader_workers_and_ranks(dataset):
    everything = set(InMemoryPairs(dataset, "train").keys)
    assert len(everything) == PAIRS
    for epoch in (0, 1):
        seen = []
        per_rank = []
        for rank in (0, 1):
            ds = PairShardDataset(dataset, "train", shuffle_buffer=8, seed=1, rank=rank, world_size=2)
            ds.set_epoch(epoch)
            keys = [k for batch in DataLoader(ds, batch_size=4, num_workers=2) for k in batch["key"]]
            assert len(keys) == ds.num_pairs
            per_rank.append(keys)
            seen += keys
        assert len(seen) == len(set(seen)) and set(seen) == everything
        assert sum(map(len, per_rank)) == PAIRS
    one = _keys(PairShardDataset(dataset, "train", shuffle_buffer=8, seed=1))
    assert sorted(one) == sorted(everything) and one == _keys(PairShardDataset(dataset, "train", shuffle_buffer=8,
                                                                               seed=1))
    batch = next(iter(DataLoader(PairShardDataset(dataset, "train"), batch_size=4)))
    pair = stack_pair({"rgb": batch["rgb_t"], "depth": batch["depth_t"]},
                      {"rgb": batch["rgb_t1"], "depth": batch["depth_t1"]}, "rgbd")
    assert pair.shape == (4, 8, 64, 64) and batch["egomotion"].dtype == torch.float32


def test_max_pairs_keeps_the_first_whole_shards_and_refuses_a_cut_inside_one(dataset):
    everything = InMemoryPairs(dataset, "train").keys  # shard order: 20 + 20 + 10 pairs
    first = PairShardDataset(dataset, "train", shuffle_buffer=1, max_pairs=40)
    assert first.total_pairs == first.num_pairs == 40
    assert sorted(_keys(first)) == sorted(everything[:40])
    assert PairShardDataset(dataset, "train", max_pairs=PAIRS).total_pairs == PAIRS
    halves = [PairShardDataset(dataset, "train", max_pairs=40, rank=r, world_size=2) for r in (0, 1)]
    assert sorted(_keys(halves[0]) + _keys(halves[1])) == sorted(everything[:40])
    with pytest.raises(PairDataError, match=r"manifest\.json: the first 30 pairs end inside shard 1; take whole "
                                            r"shards \(20 or 40 pairs\)"):
        PairShardDataset(dataset, "train", max_pairs=30)
    with pytest.raises(PairDataError, match=r"manifest\.json: the first 10 pairs end inside shard 0; take whole "
                                            r"shards \(20 pairs\)"):
        PairShardDataset(dataset, "train", max_pairs=10)
    with pytest.raises(PairDataError, match="cannot take the first 51 pairs of a split of 50"):
        PairShardDataset(dataset, "train", max_pairs=51)


def test_max_pairs_reads_the_leading_shards_of_an_unfinished_collection(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    manifest = root / "train" / "manifest.json"
    unfinished = json.loads(manifest.read_text())
    unfinished["shards"] = [e for e in unfinished["shards"] if e["index"] != 1]  # shards 0 and 2 written, 1 not yet
    unfinished["complete"] = False
    manifest.write_text(json.dumps(unfinished))
    first = PairShardDataset(root, "train", shuffle_buffer=1, max_pairs=20)
    assert sorted(_keys(first)) == sorted(InMemoryPairs(dataset, "train").keys[:20])
    with pytest.raises(PairDataError, match=rf"{manifest}: unfinished collection \({PAIRS} pairs asked\); its "
                                            r"first 40 pairs are not all collected yet \(shards 0-0, 20 pairs"):
        PairShardDataset(root, "train", max_pairs=40)
    with pytest.raises(PairDataError, match=f"{manifest}.*unfinished"):
        PairShardDataset(root, "train")  # all of it: refused until collect has finished


def test_stored_pairs_equal_a_replay_of_the_env(dataset):
    pairs = InMemoryPairs(dataset, "train")
    scale = 1.0 / 131070 + 1e-6  # uint16 depth error bound (plus float32 rounding)
    for i in (0, 7, 23, 41):
        sample = pairs[i]
        split, shard, block, episode = sample["episode_id"].split("-")
        stream, name = vo_pairs.offline_stream(SEED, split, int(shard[1:]))
        sid, episodes, seeds = vo_pairs.house_block(TINY, split, stream, int(block[1:]), name)
        assert sid == sample["scene_id"]
        index = int(episode[1:])
        env = PointNavEnv(TINY, episodes)
        oracle = HeuristicPlanner(env)
        obs, _ = env.reset(seed=seeds[index], options={"episode_index": index})
        for _ in range(sample["step"]):
            obs, *_ = env.step(oracle.act(obs))
        action = oracle.act(obs)
        after, _, _, _, info = env.step(action)
        env.close()
        assert int(sample["action"]) == action
        assert torch.equal(sample["egomotion"], torch.from_numpy(info["egomotion"].astype(np.float32)))
        assert np.array_equal(sample["rgb_t"].numpy(), obs["rgb"])
        assert np.array_equal(sample["rgb_t1"].numpy(), after["rgb"])
        assert np.abs(sample["depth_t"].numpy() - obs["depth"]).max() <= scale
        assert np.abs(sample["depth_t1"].numpy() - after["depth"]).max() <= scale


def _every_step_pairs(config, split, stream, name, n, oracle_cls=HeuristicPlanner):
    """The first ``n`` pairs of a stream as stream version 1 made them: every step rendered, the oracle given the
    observation, the keep decision drawn after the step; (obs, after, action, egomotion, episode id, t) each."""
    out = []
    fraction = config.vo_data.fraction(split)
    for block in itertools.count():
        _, episodes, seeds = vo_pairs.house_block(config, split, stream, block, name)
        if not episodes:
            continue
        env = PointNavEnv(config, episodes)
        oracle = oracle_cls(env)
        try:
            for i, env_seed in enumerate(seeds):
                keep = np.random.default_rng([*stream, block, i])
                obs, _ = env.reset(seed=env_seed, options={"episode_index": i})
                done, t = False, 0
                while not done:
                    action = oracle.act(obs)
                    after, _, terminated, truncated, info = env.step(action)
                    done = terminated or truncated
                    if action != STOP and keep.random() < fraction:
                        out.append((obs, after, action, info["egomotion"], info["episode_id"], t))
                        if len(out) == n:
                            return out
                    obs, t = after, t + 1
        finally:
            env.close()


def _counting(method, calls):
    def wrapped(self, *args, **kwargs):
        calls.append(args)
        return method(self, *args, **kwargs)
    return wrapped


@pytest.mark.parametrize("split", ["train", "val"])
def test_the_stream_renders_only_kept_frames_and_yields_the_every_step_pairs(split, monkeypatch):
    calls = []
    monkeypatch.setattr(Renderer, "render", _counting(Renderer.render, calls))
    n = 30
    stream, name = vo_pairs.offline_stream(SEED, split, 0)
    reference = _every_step_pairs(TINY, split, stream, name, n)
    every_step = len(calls)
    calls.clear()
    with contextlib.closing(vo_pairs.pair_stream(TINY, split, stream, name)) as records:
        got = list(itertools.islice(records, n))
    for record, (obs, after, action, egomotion, episode_id, t) in zip(got, reference, strict=True):
        assert (record.action, record.episode_id, record.step) == (action, episode_id, t)
        assert np.array_equal(record.egomotion, egomotion)
        for mine, theirs in ((record.rgb_t, obs["rgb"]), (record.depth_t, obs["depth"]),
                             (record.rgb_t1, after["rgb"]), (record.depth_t1, after["depth"])):
            assert mine.dtype == theirs.dtype and np.array_equal(mine, theirs)
    # Rendered: frames t and t + 1 of every kept step t, each once.
    needed = {(r.episode_id, t) for r in got for t in (r.step, r.step + 1)}
    assert len(calls) == len(needed)
    if split == "train":  # keep fraction 0.2: about 1 - 0.8^2 = 36 % of the frames
        assert len(calls) < 0.6 * every_step, (len(calls), every_step)


@pytest.mark.parametrize("split, pairs", [("train", 120), ("val", 240)])
def test_kept_fraction_of_steps_matches_the_config(tmp_path, split, pairs):
    config = replace(TINY, vo_data=replace(TINY.vo_data, pairs_per_shard=pairs // 2))
    p = config.vo_data.fraction(split)
    m = collect(tmp_path, split, pairs, config, seed=0, workers=0, progress=False)
    # Each non-STOP step is kept with probability p and a shard stops at its last kept step, so the steps run
    # are negative binomial: mean pairs / p, sd sqrt(pairs (1 - p)) / p. Allow 4 sd.
    steps = m["totals"]["steps"]
    assert abs(steps - pairs / p) <= 4 * np.sqrt(pairs * (1 - p)) / p, (steps, pairs / p)
    assert set(InMemoryPairs(tmp_path, split).action.tolist()) <= {MOVE_FORWARD, TURN_LEFT, TURN_RIGHT}


def test_online_pairs_are_valid_and_differ_across_workers():
    ds = OnlinePairDataset(TINY, "train", seed=0, shuffle_buffer=4, num_pairs=12)
    samples = list(online_loader(ds, batch_size=None, num_workers=2))
    assert len(samples) == 12
    by_worker = {w: [s for s in samples if f"-w{w}-" in s["key"]] for w in (0, 1)}
    assert len(by_worker[0]) == len(by_worker[1]) == 6
    for s in samples:
        assert s["rgb_t"].shape == (64, 64, 3) and s["rgb_t"].dtype == torch.uint8
        assert s["depth_t1"].shape == (64, 64, 1) and 0 <= s["depth_t1"].min() <= s["depth_t1"].max() <= 1
        assert int(s["action"]) in (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT)
        ego = s["egomotion"]
        assert ego.shape == (4,) and torch.isfinite(ego).all()
        if int(s["action"]) == MOVE_FORWARD:
            assert ego[2] <= 0.0  # forward is -z in the agent frame (a collision may stop it)
        else:
            assert (ego[3] > 0) == (int(s["action"]) == TURN_LEFT)
    assert {s["episode_id"] for s in by_worker[0]}.isdisjoint(s["episode_id"] for s in by_worker[1])
    for a in by_worker[0]:
        assert not any(torch.equal(a["rgb_t"], b["rgb_t"]) for b in by_worker[1])


def test_online_dataset_refuses_a_forked_gl_context():
    gl_context()
    ds = OnlinePairDataset(TINY, "train", num_pairs=2)
    loader = DataLoader(ds, batch_size=None, num_workers=1, multiprocessing_context="fork")
    with pytest.raises(RuntimeError, match="spawn"):
        next(iter(loader))


def test_shuffle_buffer_yields_each_item_once_in_a_seeded_order():
    items = list(range(100))
    a = list(shuffle_buffer(items, 10, np.random.default_rng(0)))
    assert sorted(a) == items and a != items
    assert a == list(shuffle_buffer(items, 10, np.random.default_rng(0)))
    assert a != list(shuffle_buffer(items, 10, np.random.default_rng(1)))
    assert list(shuffle_buffer(items, 1, np.random.default_rng(0))) == items
    assert sorted(shuffle_buffer(items, 1000, np.random.default_rng(0))) == items


def test_uint16_depth_errs_by_at_most_half_a_step():
    depth = np.random.default_rng(0).random((32, 32, 1), dtype=np.float32)
    depth[0, 0, 0], depth[0, 1, 0] = 0.0, 1.0
    for scale in (1.0, 10.0):
        stored = vo_pairs.encode_depth(depth * scale, "uint16", scale)
        decoded = vo_pairs.decode_depth(stored, scale)
        assert stored.dtype == np.uint16 and decoded.dtype == np.float32
        assert np.abs(decoded - depth * scale).max() <= scale * (0.5 / 65535 + 1e-6)
        assert decoded[0, 0, 0] == 0.0
    assert np.array_equal(vo_pairs.decode_depth(vo_pairs.encode_depth(depth, "float32", 1.0), 1.0), depth)


def test_npy_members_read_fast_equal_np_load_and_bad_ones_fail_naming_the_member(tmp_path):
    import io

    rng = np.random.default_rng(0)
    spec = {"shape": [9, 16, 3], "dtype": "uint8"}
    array = rng.integers(0, 256, (9, 16, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    np.save(buffer, array)
    got = shards._load_array(buffer.getvalue(), tmp_path / "s.tar", "k.rgb_t.npy", spec)
    assert np.array_equal(got, array) and got.dtype == np.uint8 and got.flags.writeable
    fortran = io.BytesIO()
    np.save(fortran, np.asfortranarray(array))  # another header: the np.load path, same pixels
    assert np.array_equal(shards._load_array(fortran.getvalue(), tmp_path / "s.tar", "k.rgb_t.npy", spec), array)
    other = io.BytesIO()
    np.save(other, array[:, :8])
    with pytest.raises(PairDataError, match=r"s\.tar: member k\.rgb_t\.npy is uint8\[9, 8, 3\]"):
        shards._load_array(other.getvalue(), tmp_path / "s.tar", "k.rgb_t.npy", spec)
    with pytest.raises(PairDataError, match=r"member k\.rgb_t\.npy is not a \.npy array"):
        shards._load_array(buffer.getvalue()[:100], tmp_path / "s.tar", "k.rgb_t.npy", spec)
    with pytest.raises(PairDataError, match="not a .npy array"):
        shards._load_array(buffer.getvalue()[:-1], tmp_path / "s.tar", "k.rgb_t.npy", spec)  # truncated data
