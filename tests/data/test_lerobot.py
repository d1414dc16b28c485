"""LeRobot v3.0 writer/reader round trips, incomplete datasets, foreign v3.0 / v2.1 datasets
written here by hand (pyarrow + PyAV, after the published layout) and their import."""

import io
import json
from dataclasses import asdict
from fractions import Fraction

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from sa_moe.data.episode import Answer, RecordedEpisode, Speech
from sa_moe.data.importer import (
    LIBERO_NOOP,
    PRESETS,
    ActionRangeError,
    DatasetImportError,
    detect_key_map,
    import_dataset,
)
from sa_moe.data.lerobot import (
    DatasetError,
    IncompleteDatasetError,
    LeRobotDataset,
    finalize,
    write_episode,
    written_episodes,
)
from sa_moe.plugins.action import QuantileNormalizer
from sa_moe.plugins.speech.tts import EspeakSynthesizer, Speaker

# H.264 4:4:4 at CRF 4 on these frames: measured mean |err| 0.9-1.2, max 13 grey levels
FRAME_MAE, FRAME_MAX = 1.5, 20
# foreign fixtures are 4:2:0 (AV1, H.264) as LeRobot writes them: measured mean 1.9-2.5, max 57
FOREIGN_MAE, FOREIGN_MAX = 3.5, 70


def smooth_frames(T, H, W, seed=0):
    """uint8 [T, H, W, 3]: gradients and a soft moving blob, different per frame and seed."""
    y, x = np.mgrid[0:H, 0:W] / np.array([H, W])[:, None, None]
    out = np.empty((T, H, W, 3), np.uint8)
    for t in range(T):
        ph = seed + t / max(T, 1)
        cx, cy = 0.5 + 0.3 * np.sin(2 * np.pi * ph), 0.5 + 0.3 * np.cos(2 * np.pi * ph)
        blob = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / 0.02)
        out[t, ..., 0] = 40 + 150 * x + 60 * blob
        out[t, ..., 1] = 60 + 120 * np.sin(np.pi * y) * (0.5 + 0.5 * np.cos(2 * np.pi * ph))
        out[t, ..., 2] = 30 + 200 * blob
    return out


def assert_frames_close(got, want, mae, mx):
    assert got.shape == want.shape and got.dtype == np.uint8
    err = np.abs(got.astype(int) - want.astype(int))
    assert err.mean() < mae and err.max() < mx, (err.mean(), err.max())


def manipulation_episode(T=30, seed=0, fps=20.0):
    rng = np.random.default_rng(seed)
    duration = T / fps
    n = int(duration * 16000)
    t = np.arange(n) / 16000
    audio = (0.4 * np.sin(2 * np.pi * 220 * t) + 0.05 * rng.standard_normal(n)).astype(np.float32)
    audio[:5] = [1.0, -1.0, 0.99999, -0.99999, 0.0]  # the clipping edges of 16-bit
    return RecordedEpisode(
        task="speech_manipulation",
        split="train",
        seed=seed,
        duration=duration,
        audio=audio,
        speech=[Speech("put the bowl on the plate", 0.2, 0.9, "instruction", {"voice": "en-us"})],
        answers=[Answer("Okay.", 0.9, "answer", 0)],
        env="tabletop",
        env_task="spatial/bowl_plate",
        instruction="put the bowl on the plate",
        fps=fps,
        frames={
            "agentview_image": smooth_frames(T, 64, 64, seed),
            "robot0_eye_in_hand_image": smooth_frames(T, 32, 32, seed + 0.5),
        },
        cameras={"front": "agentview_image", "wrist": "robot0_eye_in_hand_image"},
        state=rng.standard_normal((T, 8)).astype(np.float32),
        observations={
            "robot0_gripper_force_torque": rng.standard_normal((T, 5, 6)).astype(np.float32),
            "robot0_gripper_width": rng.random(T).astype(np.float32),
        },
        actions=rng.uniform(-1, 1, (T, 7)).astype(np.float32),
        acting=np.arange(T) >= 10,
        fields={"demo_results": [True], "nested": {"a": [1, 2], "b": None}, "x": 0.1},
    ).validate()


def speech_only_episode(seed=5, split="val"):
    audio = np.random.default_rng(seed).uniform(-0.5, 0.5, 16000 * 2).astype(np.float32)
    return RecordedEpisode(
        task="asr",
        split=split,
        seed=seed,
        duration=2.5,
        audio=audio,
        speech=[Speech("hello there", 0.3, 1.4, "utterance", {"voice": "en-gb-x-rp"})],
        answers=[Answer("hello there", 1.4, "transcript", 0)],
        mode="speech_only",
        prompt="asr",
        fields={"reference": "hello there"},
    ).validate()


def assert_same_episode(got, want):
    assert got.meta() == want.meta()
    assert got.num_frames == want.num_frames
    assert got.audio.dtype == np.float32 and got.audio.shape == want.audio.shape
    assert np.abs(got.audio - want.audio).max() <= 1 / 32768
    for name in ("state", "actions", "acting"):
        a, b = getattr(got, name), getattr(want, name)
        assert (a is None) == (b is None), name
        if a is not None:
            assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert sorted(got.observations) == sorted(want.observations)
    for k, v in want.observations.items():
        assert got.observations[k].shape == v.shape and np.array_equal(got.observations[k], v)
    assert sorted(got.frames) == sorted(want.frames)
    for k, v in want.frames.items():
        assert_frames_close(got.frames[k], v, FRAME_MAE, FRAME_MAX)


@pytest.fixture(scope="module")
def ours(tmp_path_factory):
    root = tmp_path_factory.mktemp("ours")
    eps = [manipulation_episode(30, 0), speech_only_episode(), manipulation_episode(20, 1)]
    for i in (2, 0, 1):  # any order, as parallel workers finish
        write_episode(root, i, eps[i])
    finalize(root, manifest={"command": "test", "seed": 0})
    return root, eps


def test_round_trip(ours):
    root, eps = ours
    ds = LeRobotDataset(root)
    assert ds.version == "v3.0" and ds.is_ours and ds.fps == 20.0 and ds.num_episodes == 3
    for i, want in enumerate(eps):
        assert_same_episode(ds.episode(i), want)


def test_lerobot_metadata(ours):
    root, eps = ours
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 50, 2)
    assert info["splits"] == {"train": "0:1,2:3", "val": "1:2"}
    assert info["robot_type"] == "tabletop"
    assert info["sa_moe"]["format"] == "sa-moe.dataset/1"
    assert info["sa_moe"]["manifest"] == {"command": "test", "seed": 0}
    feats = info["features"]
    assert feats["observation.images.agentview_image"]["shape"] == [64, 64, 3]
    assert feats["observation.images.agentview_image"]["info"]["video.codec"] == "h264"
    assert feats["observation.robot0_gripper_force_torque"]["shape"] == [30]
    assert feats["observation.state"]["shape"] == [8] and feats["action"]["shape"] == [7]
    assert {"timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(feats)

    ep = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(e["dataset_from_index"], e["dataset_to_index"]) for e in ep] == [
        (0, 30),
        (30, 30),
        (30, 50),
    ]
    assert [e["data/file_index"] for e in ep] == [0, None, 2]
    key = "videos/observation.images.agentview_image"
    assert [e[f"{key}/to_timestamp"] for e in ep] == [1.5, None, 1.0]
    assert ep[1]["tasks"] == ["asr"] and ep[0]["tasks"] == ["put the bowl on the plate"]
    assert json.loads(ep[1]["sa_moe/meta"]) == eps[1].meta()
    assert not (root / "data/chunk-000/file-001.parquet").exists()  # speech-only: no data
    rows = LeRobotDataset(root).episodes_table()
    assert [r["meta"] for r in rows] == [e.meta() for e in eps] and rows[2]["length"] == 20

    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert dict(zip(tasks["task"].to_pylist(), tasks["task_index"].to_pylist())) == {
        "put the bowl on the plate": 0,
        "asr": 1,
    }
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["task"]  # pd.read_parquet: indexed by task

    data = pq.read_table(root / "data/chunk-000/file-002.parquet")
    assert data["index"].to_pylist() == list(range(30, 50))  # global, set by finalize
    assert set(data["task_index"].to_pylist()) == {0}
    assert data["timestamp"].type == pa.float32()

    stats = json.loads((root / "meta/stats.json").read_text())
    actions = np.concatenate([eps[0].actions, eps[2].actions]).astype(np.float64)
    np.testing.assert_allclose(stats["action"]["mean"], actions.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["std"], actions.std(0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["q01"], np.quantile(actions, 0.01, axis=0))
    assert stats["action"]["count"] == [50] and stats["index"]["max"] == [49]
    img = stats["observation.images.agentview_image"]
    assert np.asarray(img["mean"]).shape == (3, 1, 1) and img["count"] == [50]
    frames = np.concatenate([e.frames["agentview_image"] for e in (eps[0], eps[2])]) / 255.0
    np.testing.assert_allclose(np.asarray(img["mean"]).ravel(), frames.mean((0, 1, 2)))
    assert "sa_moe.acting" not in stats  # bools have no stats


def test_refinalize_is_stable(ours):
    root, _ = ours
    before = {p: p.read_bytes() for p in sorted(root.glob("data/*/*.parquet"))}
    finalize(root, manifest={"command": "test", "seed": 0})
    assert {p: p.read_bytes() for p in sorted(root.glob("data/*/*.parquet"))} == before
    assert LeRobotDataset(root).num_episodes == 3


def test_incomplete_dataset_is_refused(tmp_path):
    for i in (0, 2):
        write_episode(tmp_path, i, speech_only_episode(i))
    with pytest.raises(IncompleteDatasetError, match=r"episodes 1 of 0\.\.2 are missing"):
        finalize(tmp_path, manifest={})
    with pytest.raises(IncompleteDatasetError, match=r"episodes 1, 3-4 of 0\.\.4 are missing"):
        finalize(tmp_path, manifest={}, num_episodes=5)
    with pytest.raises(DatasetError, match=r"episodes 2 beyond the 2 expected"):
        finalize(tmp_path, manifest={}, num_episodes=2)
    with pytest.raises(
        IncompleteDatasetError, match=r"no meta/info.json.*2 episode records.*rerun"
    ):
        LeRobotDataset(tmp_path)
    write_episode(tmp_path, 1, speech_only_episode(1))
    finalize(tmp_path, manifest={})
    assert LeRobotDataset(tmp_path).num_episodes == 3 and written_episodes(tmp_path) == [0, 1, 2]
    write_episode(tmp_path, 3, speech_only_episode(3))  # generation resumed: incomplete again
    with pytest.raises(IncompleteDatasetError, match="4 episode records"):
        LeRobotDataset(tmp_path)
    with pytest.raises(DatasetError, match="not a LeRobot dataset"):
        LeRobotDataset(tmp_path / "nowhere")


def test_mixed_fps_is_refused(tmp_path):
    for i, fps in enumerate((20.0, 10.0)):
        ep = speech_only_episode(i)
        ep.fps, ep.actions = fps, np.zeros((4, 7), np.float32)
        write_episode(tmp_path, i, ep)
    with pytest.raises(DatasetError, match="different fps"):
        finalize(tmp_path, manifest={})


# --------------------------------------------------------------------------- foreign datasets
TASKS = ["put the bowl on the plate", "open the top drawer"]


def encode(path, frames, fps, codec, pix_fmt, options):
    """One mp4 holding ``frames`` back to back (several episodes, as LeRobot v3.0 does)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        s = out.add_stream(codec, rate=Fraction(fps))
        s.width, s.height, s.pix_fmt, s.options = frames.shape[2], frames.shape[1], pix_fmt, options
        for t, img in enumerate(frames):
            f = av.VideoFrame.from_ndarray(img, format="rgb24")
            f.pts, f.time_base = t, Fraction(1, fps)
            out.mux(s.encode(f))
        out.mux(s.encode())


def png(img):
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def video_feature(h, w, fps, codec, pix_fmt):
    return {
        "dtype": "video",
        "shape": [h, w, 3],
        "names": ["height", "width", "channels"],
        "info": {"video.height": h, "video.width": w, "video.codec": codec,
                 "video.pix_fmt": pix_fmt, "video.is_depth_map": False, "video.fps": fps,
                 "video.channels": 3, "has_audio": False},
    }  # fmt: skip


def scalar_features():
    return {
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def demo(T, seed):
    rng = np.random.default_rng(seed)
    state = rng.standard_normal((T, 8)).astype(np.float32)
    actions = rng.uniform(-0.9, 0.9, (T, 7)).astype(np.float32)
    actions[:, -1] = np.where(np.arange(T) < T // 2, -1.0, 1.0)
    return state, actions


@pytest.fixture(scope="module")
def foreign_v30(tmp_path_factory):
    """LeRobot v3.0 as lerobot/libero ports store it: two episodes in one data file and in one
    AV1 mp4 per camera (the second episode from 1.2 s on), tasks.parquet indexed by the task."""
    root = tmp_path_factory.mktemp("v30")
    fps, lengths = 10, [12, 9]
    eps = []
    for e, T in enumerate(lengths):
        state, actions = demo(T, e)
        frames = {"observation.images.image": smooth_frames(T, 64, 64, e),
                  "observation.images.image2": smooth_frames(T, 48, 48, e + 0.3)}  # fmt: skip
        eps.append((state, actions, frames, e))
    rows, starts = [], np.cumsum([0, *lengths])
    for e, (state, actions, _, task) in enumerate(eps):
        for t in range(lengths[e]):
            rows.append({"observation.state": state[t].tolist(), "action": actions[t].tolist(),
                         "timestamp": t / fps, "frame_index": t, "episode_index": e,
                         "index": int(starts[e]) + t, "task_index": task})  # fmt: skip
    schema = pa.schema([("observation.state", pa.list_(pa.float32())),
                        ("action", pa.list_(pa.float32())), ("timestamp", pa.float32()),
                        ("frame_index", pa.int64()), ("episode_index", pa.int64()),
                        ("index", pa.int64()), ("task_index", pa.int64())])  # fmt: skip
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows, schema), root / "data/chunk-000/file-000.parquet")
    for key in eps[0][2]:
        allframes = np.concatenate([ep[2][key] for ep in eps])
        encode(root / f"videos/{key}/chunk-000/file-000.mp4", allframes, fps, "libsvtav1",
               "yuv420p", {"crf": "20", "preset": "10"})  # fmt: skip
    episodes = []
    for e, T in enumerate(lengths):
        row = {"episode_index": e, "tasks": [TASKS[e]], "length": T, "data/chunk_index": 0,
               "data/file_index": 0, "dataset_from_index": int(starts[e]),
               "dataset_to_index": int(starts[e + 1])}  # fmt: skip
        for key in eps[0][2]:
            row |= {f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                    f"videos/{key}/from_timestamp": starts[e] / fps,
                    f"videos/{key}/to_timestamp": starts[e + 1] / fps}  # fmt: skip
        row |= {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                "stats/action/mean": [0.0] * 7}  # fmt: skip
        episodes.append(row)
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(
        pa.Table.from_pylist(episodes), root / "meta/episodes/chunk-000/file-000.parquet"
    )
    # pandas' to_parquet of DataFrame({"task_index": ...}, index=tasks): an unnamed index
    pandas = {"index_columns": ["__index_level_0__"], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64"},
        {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode"}]}  # fmt: skip
    tasks = pa.table({"task_index": pa.array([0, 1], pa.int64()), "__index_level_0__": TASKS})
    pq.write_table(tasks.replace_schema_metadata({"pandas": json.dumps(pandas)}),
                   root / "meta/tasks.parquet")  # fmt: skip
    info = {
        "codebase_version": "v3.0", "robot_type": "panda", "total_episodes": 2,
        "total_frames": sum(lengths), "total_tasks": 2, "chunks_size": 1000,
        "data_files_size_in_mb": 100, "video_files_size_in_mb": 200, "fps": fps,
        "splits": {"train": "0:2"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": {
            "observation.images.image": video_feature(64, 64, fps, "av1", "yuv420p"),
            "observation.images.image2": video_feature(48, 48, fps, "av1", "yuv420p"),
            "observation.state": {"dtype": "float32", "shape": [8], "names": None},
            "action": {"dtype": "float32", "shape": [7], "names": None},
            **scalar_features(),
        },
    }  # fmt: skip
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    return root, eps


@pytest.fixture(scope="module")
def foreign_v21(tmp_path_factory):
    """LeRobot v2.1 as openpi's LIBERO port names its keys: one parquet per episode, ``image``
    as an mp4 per episode, ``wrist_image`` as PNG bytes inside the parquet."""
    root = tmp_path_factory.mktemp("v21")
    fps, lengths = 10, [8, 11]
    eps, start = [], 0
    for e, T in enumerate(lengths):
        state, actions = demo(T, 10 + e)
        front, wrist = smooth_frames(T, 64, 64, 7 + e), smooth_frames(T, 32, 32, 9 + e)
        table = pa.table({
            "wrist_image": pa.array([{"bytes": png(w), "path": None} for w in wrist],
                                    pa.struct([("bytes", pa.binary()), ("path", pa.string())])),
            "state": pa.FixedSizeListArray.from_arrays(pa.array(state.ravel()), 8),
            "actions": pa.FixedSizeListArray.from_arrays(pa.array(actions.ravel()), 7),
            "timestamp": pa.array(np.arange(T, dtype=np.float32) / fps),
            "frame_index": pa.array(np.arange(T)), "episode_index": pa.array(np.full(T, e)),
            "index": pa.array(start + np.arange(T)), "task_index": pa.array(np.full(T, 1 - e)),
        })  # fmt: skip
        (root / "data/chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / f"data/chunk-000/episode_{e:06d}.parquet")
        encode(root / f"videos/chunk-000/image/episode_{e:06d}.mp4", front, fps, "libx264",
               "yuv420p", {"crf": "18"})  # fmt: skip
        eps.append((state, actions, {"image": front, "wrist_image": wrist}, 1 - e))
        start += T
    meta = root / "meta"
    meta.mkdir()
    (meta / "episodes.jsonl").write_text("".join(
        json.dumps({"episode_index": e, "tasks": [TASKS[1 - e]], "length": T}) + "\n"
        for e, T in enumerate(lengths)))  # fmt: skip
    (meta / "tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": k, "task": t}) + "\n" for k, t in enumerate(TASKS))
    )
    (meta / "episodes_stats.jsonl").write_text(
        "".join(json.dumps({"episode_index": e, "stats": {}}) + "\n" for e in range(2))
    )
    info = {
        "codebase_version": "v2.1", "robot_type": "panda", "total_episodes": 2,
        "total_frames": sum(lengths), "total_tasks": 2, "total_videos": 2, "total_chunks": 1,
        "chunks_size": 1000, "fps": fps, "splits": {"train": "0:2"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": {
            "image": video_feature(64, 64, fps, "h264", "yuv420p"),
            "wrist_image": {"dtype": "image", "shape": [32, 32, 3],
                            "names": ["height", "width", "channel"]},
            "state": {"dtype": "float32", "shape": [8], "names": ["state"]},
            "actions": {"dtype": "float32", "shape": [7], "names": ["actions"]},
            **scalar_features(),
        },
    }  # fmt: skip
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    return root, eps


@pytest.mark.parametrize("which", ["foreign_v30", "foreign_v21"])
def test_read_foreign(which, request):
    root, eps = request.getfixturevalue(which)
    ds = LeRobotDataset(root)
    assert not ds.is_ours and ds.num_episodes == 2 and ds.fps == 10
    rows = ds.episodes_table()
    assert [r["meta"]["instruction"] for r in rows] == [TASKS[e[3]] for e in eps]
    assert "stats/action/mean" not in rows[0] and rows[1]["length"] == len(eps[1][1])
    for i, (state, actions, frames, task) in enumerate(eps):
        ep = ds.episode(i)
        assert ep.instruction == TASKS[task] and ep.audio.shape == (0,) and ep.speech == []
        assert ep.num_frames == len(actions) and ep.fps == 10
        assert np.array_equal(ep.state, state) and np.array_equal(ep.actions, actions)
        assert sorted(ep.frames) == sorted(frames)
        for key, want in frames.items():
            bound = (
                (0.01, 1) if ds.features[key]["dtype"] == "image" else (FOREIGN_MAE, FOREIGN_MAX)
            )
            assert_frames_close(ep.frames[key], want, *bound)


@pytest.fixture(scope="module")
def voice(tmp_path_factory):
    return EspeakSynthesizer(cache_dir=tmp_path_factory.mktemp("tts"))


@pytest.mark.parametrize(
    ("which", "preset"), [("foreign_v30", "libero_lerobot"), ("foreign_v21", "libero_openpi")]
)
def test_import(which, preset, request, tmp_path, voice):
    root, eps = request.getfixturevalue(which)
    assert detect_key_map(LeRobotDataset(root).features).name == preset
    report = import_dataset(root, tmp_path, synthesize=voice, split="train", seed=100)
    assert (report.key_map, report.episodes, report.skipped) == (preset, 2, 0)
    ds = LeRobotDataset(tmp_path)
    assert (
        ds.is_ours and ds.fps == 10 and ds.info["sa_moe"]["manifest"]["key_map"]["name"] == preset
    )
    km = PRESETS[preset]
    for j, (state, actions, frames, task) in enumerate(eps):
        ep = ds.episode(j)
        (sp,) = ep.speech
        assert (ep.task, ep.instruction, sp.text, sp.kind) == (
            "speech_manipulation", TASKS[task], TASKS[task], "instruction")  # fmt: skip
        assert sp.start == 0.5 and sp.speaker == asdict(Speaker(**sp.speaker))
        hold = ep.fields["hold_frames"]
        assert hold / 10 >= sp.end > (hold - 1) / 10  # the demonstration starts after the speech
        assert ep.num_frames == hold + len(actions) and ep.duration == ep.num_frames / 10
        assert np.array_equal(ep.actions[hold:], actions)
        assert np.array_equal(ep.actions[:hold], np.tile(np.float32(LIBERO_NOOP), (hold, 1)))
        assert not ep.acting[:hold].any() and ep.acting[hold:].all()
        assert np.array_equal(ep.state[hold:], state) and np.array_equal(
            ep.state[:hold], state[[0] * hold]
        )
        assert ep.cameras == {"front": "agentview_image", "wrist": "robot0_eye_in_hand_image"}
        front = ep.frames["agentview_image"]
        assert_frames_close(front[hold:], frames[km.cameras["front"]], FOREIGN_MAE, FOREIGN_MAX)
        assert_frames_close(front[:hold], np.repeat(front[hold : hold + 1], hold, 0), 1.0, 10)
        speech = ep.audio[int(0.5 * 16000) : int(sp.end * 16000)]
        assert np.abs(ep.audio[:7000]).max() == 0 and np.abs(speech).max() > 0.05
        assert ep.seed == 100 + j and ep.fields["source_episode"] == j
    again = import_dataset(root, tmp_path, synthesize=voice, split="train", seed=100)
    assert (again.episodes, again.skipped) == (0, 2)  # resumed: nothing left to do


def test_key_map_detection_error():
    with pytest.raises(
        DatasetImportError, match=r"no key-map preset.*cam \(video\).*libero_openpi"
    ):
        detect_key_map({"cam": {"dtype": "video"}, "qpos": {"dtype": "float32"}})


def test_out_of_range_actions(foreign_v30, tmp_path, voice):
    root, eps = foreign_v30
    actions = np.concatenate([e[1] for e in eps]).astype(np.float64)
    narrow = QuantileNormalizer(q01=np.full(7, -0.5), q99=np.full(7, 0.5))
    want = ((actions < -0.5) | (actions > 0.5)).sum(0)
    with pytest.raises(ActionRangeError) as err:
        import_dataset(root, tmp_path / "refused", synthesize=voice, normalizer=narrow)
    msg = str(err.value)
    assert f"dim 0: {want[0]}" in msg and f"dim 6: {want[6]}" in msg
    assert "refit the FAST tokenizer" in msg and "out_of_range='report'" in msg
    assert not (tmp_path / "refused").exists()  # refused before anything was written
    report = import_dataset(
        root, tmp_path / "kept", synthesize=voice, normalizer=narrow, out_of_range="report"
    )
    assert report.out_of_range == want.tolist() and report.checked == actions.size
    manifest = LeRobotDataset(tmp_path / "kept").info["sa_moe"]["manifest"]
    assert manifest["action_check"]["out_of_range"] == want.tolist()
    ok = QuantileNormalizer.fit(actions, q_low=0.0, q_high=1.0)
    assert (
        import_dataset(root, tmp_path / "fine", synthesize=voice, normalizer=ok).out_of_range
        == [0] * 7
    )
