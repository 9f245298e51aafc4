"""gsg batch: the jobs file, the output rules, the tables, and a batch on a local Ray (2 CPUs):
a failing job, resuming, and the same numbers as running the jobs one by one (--serial)."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import pytest
import yaml

from gsg_core.batch.folders import write_marker
from gsg_core.batch.jobs import Job, build_jobs
from gsg_core.batch.tables import numbers
from gsg_core.cli.main import main
from gsg_core.errors import ConfigError

TINY = ["source.width=64", "source.height=48", "source.frames=3"]
SCENES = ["synthetic-small-0", "synthetic-small-1", "synthetic-small-2"]


def _write(path: Path, body: dict) -> Path:
    path.write_text(yaml.safe_dump(body, sort_keys=False), encoding="utf-8")
    return path


def _jobs_body(broken: Path | None = None) -> dict:
    scenes = [{"preset": "small", "seed": [0, 1, 2], "set": TINY}]
    if broken is not None:  # exists when the file is read; the replica source fails at run time
        scenes.append({"name": "broken", "source": "replica", "path": str(broken)})
    return {
        "scenes": scenes,
        "set": ["mapping.final_iterations=2"],
        "variants": [{"name": "a"}, {"name": "b", "set": ["mapping.iterations=2"]}],
        "steps": ["run", "eval recon", "eval semseg", "eval graph"],
    }


# ---------------------------------------------------------------------------------------------
# the jobs file


@pytest.mark.parametrize(
    "body, where",
    [
        ({"scenes": [{"preset": "small"}], "bogus": 1}, "unknown key 'bogus'"),
        ({"scenes": [{"preset": "small", "seeds": [1]}]}, "scenes[0]: unknown key 'seeds'"),
        ({"scenes": [{}], "variants": [{"name": "a", "sets": []}]},
         "variants[0]: unknown key 'sets'"),
        ({"scenes": [{}], "eval": {"recon_every": 2}}, "eval: unknown key 'recon_every'"),
        ({"scenes": [{}], "steps": ["run", "eval traj"]}, "steps[1]: unknown step 'eval traj'"),
        ({"scenes": [{}], "steps": ["eval recon"]}, "the first step must be 'run'"),
        ({"scenes": [{}], "variants": [{"set": []}]}, "variants[0].name: required value"),
        ({"scenes": [{"seed": "x"}]}, "scenes[0].seed: expected"),
        ({"scenes": [{}], "variants": [{"name": "a"}, {"name": "a"}]}, "is also variants[0]"),
        ({"scenes": [{"seed": [1, 1]}]}, "is also that of"),
        ({"scenes": [{"source": "replica", "path": "nowhere/*"}]}, "matches nothing"),
        ({"scenes": [{}], "set": ["mapping.no_such_option=1"]}, "unknown key 'no_such_option'"),
    ],
)
def test_a_bad_jobs_file_is_refused_naming_the_file_and_key(tmp_path, body, where):
    path = _write(tmp_path / "jobs.yaml", body)
    with pytest.raises(ConfigError) as exc:
        build_jobs(path, tmp_path / "out")
    assert str(path) in str(exc.value) and where in str(exc.value)


def test_a_bad_jobs_file_exits_2_before_writing(tmp_path, capsys):
    path = _write(tmp_path / "jobs.yaml", {"scenes": [{"preset": "small", "seeds": [1]}]})
    assert main(["batch", str(path), "--out", str(tmp_path / "out"), "--serial"]) == 2
    assert "unknown key 'seeds'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_scenes_times_variants_with_overrides_in_order(tmp_path):
    data = tmp_path / "data"
    for name in ("room_b", "room_a", "room_a_after", "room_b_after"):
        (data / name).mkdir(parents=True)
    (tmp_path / "cfg").mkdir()
    _write(tmp_path / "cfg" / "slow.yaml", {"mapping": {"iterations": 7, "seed": 4}})
    path = _write(tmp_path / "jobs.yaml", {
        "scenes": [
            {"source": "replica", "path": "data/room_?", "after": "data/{name}_after",
             "set": ["mapping.iterations=9", "mapping.keyframe_every=3"]},
            {"preset": "small", "seed": 5, "name": "tiny",
             "after_set": ["source.visit=after", "source.disappear=1"]},
        ],
        "set": ["mapping.final_iterations=2"],
        "variants": [{"name": "x", "set": ["mapping.iterations=3"]},
                     {"name": "y", "config": "cfg/slow.yaml"}],
        "steps": ["run", "update", "eval changes"],
    })  # fmt: skip
    jobs = build_jobs(path, tmp_path / "out")
    assert [j.name for j in jobs] == ["room_a/x", "room_a/y", "room_b/x", "room_b/y",
                                      "tiny/x", "tiny/y"]  # fmt: skip
    assert jobs[0].folder == (tmp_path / "out" / "room_a" / "x").resolve()
    a_x, a_y, tiny_x = jobs[0], jobs[1], jobs[4]
    assert a_x.config["source"] == {"type": "replica", "path": str((data / "room_a").resolve())}
    assert a_x.update_config["source"]["path"] == str((data / "room_a_after").resolve())
    # the variant's set wins over the scene's, which wins over the top-level set and the file
    assert a_x.config["mapping"] == {"iterations": 3, "keyframe_every": 3, "final_iterations": 2}
    assert a_y.config["mapping"] == {"iterations": 9, "seed": 4, "keyframe_every": 3,
                                     "final_iterations": 2}  # fmt: skip
    assert tiny_x.config["source"] == {"type": "synthetic", "preset": "small", "seed": 5}
    assert tiny_x.update_config["source"] == {**tiny_x.config["source"], "visit": "after",
                                              "disappear": 1}  # fmt: skip
    assert len({j.key() for j in jobs}) == len(jobs)


def test_the_update_step_needs_the_changed_visit(tmp_path):
    path = _write(tmp_path / "jobs.yaml", {"scenes": [{"preset": "small"}],
                                           "steps": ["run", "update"]})  # fmt: skip
    with pytest.raises(ConfigError, match=r"scenes\[0\]: step 'update' needs"):
        build_jobs(path, tmp_path / "out")


# ---------------------------------------------------------------------------------------------
# output rules


def test_a_folder_gsg_batch_did_not_write_is_refused(tmp_path, capsys):
    jobs = _write(tmp_path / "jobs.yaml", _jobs_body())
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["batch", str(jobs), "--out", str(out), "--serial"]) == 2
    assert "not a batch folder" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_job_folder_with_foreign_files_is_refused_and_kept(tmp_path, capsys):
    jobs = _write(tmp_path / "jobs.yaml", _jobs_body())
    out = tmp_path / "out"
    out.mkdir()
    write_marker(out)
    job = out / "synthetic-small-1" / "b"
    job.mkdir(parents=True)
    (job / "mine.txt").write_text("mine")
    assert main(["batch", str(jobs), "--out", str(out), "--serial"]) == 2
    err = capsys.readouterr().err
    assert "job synthetic-small-1/b" in err and "'mine.txt'" in err
    assert (job / "mine.txt").read_text() == "mine"
    assert not (out / "synthetic-small-0").exists()  # nothing ran


def test_without_ray_it_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    jobs = _write(tmp_path / "jobs.yaml", _jobs_body())
    assert main(["batch", str(jobs), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "pip install 'gsg[batch]'" in err and "--serial" in err
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------------------------
# tables


def test_tables_from_job_folders(tmp_path):
    def job(scene, variant):
        return Job(scene, variant, tmp_path / scene / variant, {"s": scene}, None,
                   ["run", "eval semseg"], {})  # fmt: skip

    jobs = [job("s1", "a"), job("s1", "b"), job("s2", "a"), job("s2", "b")]
    values = {("s1", "a"): 0.5, ("s1", "b"): 0.25, ("s2", "a"): 0.75}
    for j in jobs:
        j.folder.mkdir(parents=True)
        if (j.scene, j.variant) in values:
            miou = values[(j.scene, j.variant)]
            steps = {"run": {"n_gaussians": 10}, "eval semseg": {"miou": miou, "macc": None}}
            body = {"kind": "gsg-batch-job", "key": j.key(), "steps": steps}
        else:
            body = {"kind": "gsg-batch-job", "key": j.key(), "cause": "it broke"}
        name = "result.json" if (j.scene, j.variant) in values else "failed.json"
        (j.folder / name).write_text(json.dumps(body))
    from gsg_core.batch.tables import write_tables

    res = write_tables(tmp_path, jobs)
    t = res["tables"]["eval semseg"]
    assert t["mean"]["a"]["miou"] == pytest.approx(0.625) and t["mean_n"]["a"]["miou"] == 2
    assert t["mean"]["b"]["miou"] == 0.25 and t["mean_n"]["b"]["miou"] == 1
    assert t["cells"]["s2"]["b"] is None and t["mean"]["a"]["macc"] is None
    assert [s["status"] for s in res["jobs"]] == ["ok", "ok", "ok", "failed"]
    md = (tmp_path / "results.md").read_text()
    assert "| scene | a: miou | a: macc | a: fmiou | b: miou | b: macc | b: fmiou |" in md
    assert "| s2 | 0.7500 | – | – | failed | failed | failed |" in md
    assert "| **mean** | 0.6250 | – | – | 0.2500* | – | – |" in md
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert rows[0] == "step,scene,variant,metric,value"
    assert "eval semseg,mean,a,miou,0.625" in rows and "eval semseg,s2,b,miou," in rows
    # a result of another config (another key) is not counted
    (jobs[0].folder / "result.json").write_text(json.dumps({"kind": "gsg-batch-job",
                                                            "key": "other", "steps": {}}))  # fmt: skip
    assert write_tables(tmp_path, jobs)["tables"]["run"]["cells"]["s1"]["a"] is None


# ---------------------------------------------------------------------------------------------
# on a local Ray


def _descendants() -> set[int]:
    """Pids of this process's children, their children, ..."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            parent[int(d)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, todo = set(), [os.getpid()]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p and c not in found]
        found.update(kids)
        todo += kids
    return found


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray with 2 CPUs for this module; afterwards no process it started is left."""
    ray = pytest.importorskip("ray")
    before = _descendants()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        started = _descendants() - before
        ray.shutdown()
        deadline = time.monotonic() + 20
        while any(_running(p) for p in started) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert started, "Ray started no process"
        assert not [p for p in started if _running(p)], "Ray processes left after shutdown"


@pytest.fixture(scope="module")
def ray_batch(local_ray, tmp_path_factory):
    """The batch of 3 synthetic scenes + 1 broken scene × 2 variants, run once on Ray."""
    root = tmp_path_factory.mktemp("batch")
    (root / "empty").mkdir()
    jobs = _write(root / "jobs.yaml", _jobs_body(broken=root / "empty"))
    out = root / "ray"
    rc, rep = _batch(jobs, out)
    return root, jobs, out, rc, rep


def _batch(jobs: Path, out: Path, *extra: str) -> tuple[int, dict]:
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["-q", "batch", str(jobs), "--out", str(out), "--json", *extra])
    return rc, json.loads(buf.getvalue())


@pytest.mark.slow
def test_a_failing_job_is_reported_and_does_not_stop_the_others(ray_batch):
    root, _, out, rc, rep = ray_batch
    assert rc == 1
    assert rep["counts"] == {"ok": 6, "failed": 2, "skipped": 0}
    by = {(o["scene"], o["variant"]): o for o in rep["jobs"]}
    for v in ("a", "b"):
        cause = by[("broken", v)]["cause"]
        assert "folder not found" in cause and "\n" not in cause
        assert json.loads((out / "broken" / v / "failed.json").read_text())["cause"] == cause
    run = rep["tables"]["run"]
    assert run["scenes"] == [*SCENES, "broken"] and run["variants"] == ["a", "b"]
    md = (out / "results.md").read_text()
    for step in ("run", "eval recon", "eval semseg", "eval graph"):
        assert f"### {step}" in md
    assert "| broken | failed |" in md and "| **mean** |" in md


@pytest.mark.slow
def test_the_numbers_are_those_of_the_maps_and_of_gsg_eval(ray_batch, capsys):
    _, _, out, _, rep = ray_batch
    from gsg_core.io.store import load_map

    job = out / "synthetic-small-0" / "a"
    saved = load_map(job / "map")
    cell = rep["tables"]["run"]["cells"]["synthetic-small-0"]["a"]
    assert cell["n_gaussians"] == len(saved.gaussians) and cell["n_objects"] == len(saved.objects)
    assert yaml.safe_load((job / "config.yaml").read_text())["source"]["seed"] == 0
    capsys.readouterr()
    assert main(["eval", "recon", str(job / "map"), "--json"]) == 0
    recon = json.loads(capsys.readouterr().out)["train"]
    got = rep["tables"]["eval recon"]["cells"]["synthetic-small-0"]["a"]
    assert got["psnr"] == pytest.approx(recon["psnr"], rel=1e-6)
    assert got["ssim"] == pytest.approx(recon["ssim"], rel=1e-6)


@pytest.mark.slow
def test_a_second_run_skips_finished_jobs_and_an_interrupted_one_continues(ray_batch):
    _, jobs, out, _, _ = ray_batch
    finished = sorted(out.glob("synthetic-small-*/*/result.json"))
    assert len(finished) == 6
    stamps = {p: p.stat().st_mtime_ns for p in finished}
    maps = {p: p.stat().st_mtime_ns for p in out.glob("synthetic-small-*/*/map/manifest.json")}
    rc, rep = _batch(jobs, out)
    assert rc == 1 and rep["counts"] == {"ok": 0, "failed": 2, "skipped": 6}
    assert {p: p.stat().st_mtime_ns for p in finished} == stamps
    assert {p: p.stat().st_mtime_ns for p in maps} == maps
    # a job stopped before its result.json was written runs again; the rest stay
    cut = out / "synthetic-small-1" / "b" / "result.json"
    cut.unlink()
    rc, rep = _batch(jobs, out)
    assert rep["counts"] == {"ok": 1, "failed": 2, "skipped": 5}
    ran = [o for o in rep["jobs"] if o["status"] == "ok"]
    assert [(o["scene"], o["variant"]) for o in ran] == [("synthetic-small-1", "b")]
    assert cut.is_file()
    assert all(p.stat().st_mtime_ns == s for p, s in stamps.items() if p != cut)


@pytest.mark.slow
def test_serial_gives_the_same_table_as_ray(ray_batch):
    root, jobs, _, _, rep = ray_batch
    rc, serial = _batch(jobs, root / "serial", "--serial")
    assert rc == 1 and serial["counts"] == rep["counts"]
    on_ray, one_by_one = numbers(rep["tables"]), numbers(serial["tables"])
    assert on_ray == one_by_one
    for sc in SCENES:  # every ok job has its run, recon, semseg and graph numbers
        for v in ("a", "b"):
            for step, m in (("run", "n_gaussians"), ("eval recon", "psnr"),
                            ("eval semseg", "miou"), ("eval graph", "category_accuracy")):
                assert isinstance(on_ray[(step, sc, v, m)], (int, float)), (step, sc, v, m)
