"""Data sets at an object-store URL: the bytes the local folder holds, resume, training reads.

An S3 server (moto's, in this process) stands in for a cluster's bucket; the twin writes
through s3fs exactly as it would to AWS, from spawned worker processes.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twin.dataset import generate, plan
from twin.shards import ARRAYS, DatasetError, location, open_shards, shard_dir, shard_length

pytest.importorskip("s3fs")
moto_server = pytest.importorskip("moto.server")

SIZE, SHARD = 8, 4
BUCKET = "cell-data"


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """Environment of a local S3 server with an empty bucket, and its file system."""
    import s3fs

    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    env = {
        "AWS_ENDPOINT_URL": f"http://{host}:{port}",
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
        "TWINSERVO_CACHE": str(tmp_path_factory.mktemp("cache")),
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    fs = s3fs.S3FileSystem(skip_instance_cache=True)
    fs.mkdir(BUCKET)
    yield env, fs
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    server.stop()


@pytest.fixture(scope="module")
def local_b(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "B"
    generate(plan(out, "B", SIZE, 0, 128, 96, SHARD), workers=1)
    return out


def _twin(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "twin.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **env},
    )


@pytest.mark.parametrize("engine", ["pool", "ray"])
def test_two_workers_write_the_local_bytes_to_the_bucket_and_resume(s3, local_b, engine):
    """`twin dataset --out s3://...` with 2 workers, pool or Ray: every object equals the file.

    A shard whose completion mark is gone is the only one a rerun writes again.
    """
    if engine == "ray":
        pytest.importorskip("ray")
    env, fs = s3
    url = f"s3://{BUCKET}/B-{engine}"
    args = ("dataset", "approach", "--set", "B", "--size", str(SIZE), "--shard-size", str(SHARD))
    r = _twin(env, *args, "--out", url, "--workers", "2", *(["--ray"] if engine == "ray" else []))
    assert r.returncode == 0, r.stderr
    assert f"{SIZE // SHARD} shards new, 0 kept" in r.stdout
    for i in range(SIZE // SHARD):
        names = sorted(p.name for p in shard_dir(local_b, i).iterdir())
        assert sorted(Path(k).name for k in fs.ls(shard_dir(url, i))) == names
        for name in names:
            assert (
                fs.cat_file(f"{shard_dir(url, i)}/{name}")
                == (shard_dir(local_b, i) / name).read_bytes()
            ), (i, name)
    fs.invalidate_cache()
    fs.rm_file(f"{shard_dir(url, 1)}/pairs.npy")
    assert shard_length(url, 1) is None and shard_length(url, 0) == SHARD
    r = _twin(env, *args, "--out", url, "--workers", "1")
    assert r.returncode == 0 and "1 shards new, 1 kept" in r.stdout, r.stderr
    assert (
        fs.cat_file(f"{shard_dir(url, 1)}/pairs.npy")
        == (shard_dir(local_b, 1) / "pairs.npy").read_bytes()
    )


def test_training_reads_a_bucket_through_its_local_copy(s3, local_b):
    """open_shards of the URL equals the local folder's, from a cached copy fetched once."""
    _, fs = s3
    url = f"s3://{BUCKET}/B-open"
    generate(plan(url, "B", SIZE, 0, 128, 96, SHARD), workers=1)
    remote, here = open_shards(url), open_shards(local_b)
    assert len(remote) == len(here) == SIZE
    index = np.arange(SIZE)[::-1]
    np.testing.assert_array_equal(remote.images_at(index), here.images_at(index))
    np.testing.assert_array_equal(np.concatenate(remote.labels), np.concatenate(here.labels))
    copy = Path(remote.images[0].filename).parents[1]
    assert copy.is_relative_to(Path(os.environ["TWINSERVO_CACHE"]))
    stamps = {p: p.stat().st_mtime_ns for p in copy.rglob("*.npy")}
    assert len(stamps) == len(ARRAYS) * SIZE // SHARD
    open_shards(url)  # the copy is complete: no shard is fetched again
    assert {p: p.stat().st_mtime_ns for p in copy.rglob("*.npy")} == stamps
    fs.rm(url, recursive=True)
    with pytest.raises(DatasetError, match="dataset.json: not found"):
        open_shards(url)
    assert len(open_shards(copy)) == SIZE


def test_urls_say_what_is_wrong(s3, tmp_path):
    """An unknown protocol and a bucket that does not exist: one line, exit 2."""
    env, _ = s3
    with pytest.raises(DatasetError, match="nosuch://x"):
        location("nosuch://x")
    assert location(f"file://{tmp_path}/d") == tmp_path / "d"
    missing = "s3://no-bucket/B: The specified bucket does not exist"
    for url, says in (("nosuch://bucket/B", "nosuch://bucket/B"), ("s3://no-bucket/B", missing)):
        r = _twin(env, "dataset", "approach", "--set", "B", "--size", "4", "--out", url)
        assert r.returncode == 2, r.stderr
        line = r.stderr.strip().splitlines()[-1]
        assert line.startswith("error: ") and says in line, r.stderr


@pytest.mark.parametrize("nproc", [1, pytest.param(2, marks=pytest.mark.slow)])  # 2: 40 s
def test_control_train_from_a_bucket_trains_as_from_the_folder(s3, local_b, tmp_path, nproc):
    """`control train --data s3://...`: the same epochs, to the last digit, as the local folder.

    Under 2 ranks the copy is made once, before the ranks start.
    """
    import json

    env, _ = s3
    url = f"s3://{BUCKET}/B-train{nproc}"
    generate(plan(url, "B", SIZE, 0, 128, 96, SHARD), workers=1)
    history = []
    for data, out in ((url, tmp_path / "s3"), (str(local_b), tmp_path / "local")):
        cmd = [sys.executable, "-m", "control.cli", "train", "approach", "--data", data]
        cmd += ["--epochs", "2", "--batch-size", "4", "--nproc", str(nproc), "--out", str(out)]
        r = subprocess.run(
            cmd, capture_output=True, text=True, timeout=300, env={**os.environ, **env}
        )
        assert r.returncode == 0, r.stderr
        state = json.loads((out / "checkpoint.json").read_text())["state"]
        history.append([(h["train_loss"], h["val"]) for h in state["history"]])
    assert len(history[0]) == 2 and history[0] == history[1]


def test_a_grown_bucket_refreshes_its_copy_and_a_replaced_one_is_refused(s3, local_b):
    """Resumed with a larger --size, the bucket's regrown last shard replaces the cached one.

    A data set of another seed at the same URL is refused, naming the field.
    """
    _, fs = s3
    url = f"s3://{BUCKET}/B-grow"
    generate(plan(url, "B", SIZE - 2, 0, 128, 96, SHARD), workers=1)
    assert len(open_shards(url)) == SIZE - 2
    generate(plan(url, "B", SIZE, 0, 128, 96, SHARD), workers=1)
    grown, here = open_shards(url), open_shards(local_b)
    every = np.arange(SIZE)
    assert len(grown) == SIZE
    np.testing.assert_array_equal(grown.images_at(every), here.images_at(every))
    fs.rm(url, recursive=True)
    generate(plan(url, "B", SHARD, 1, 128, 96, SHARD), workers=1)
    with pytest.raises(DatasetError, match="dataset.json's seed differs from the cached"):
        open_shards(url)
