"""`agent compare --executor ray` on a real Ray cluster on 127.0.0.1 (`ray start --head`, started
here): the same episodes as the local executor, a driver killed mid-study resumes with nothing twice
and nothing lost, a Ray task killed mid-batch is `error` rows while the study goes on, and the
mistakes a user can make (no Ray, no node big enough, a model the node cannot have) say so."""
from __future__ import annotations

import ipaddress
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from comparison.reading.diff import differences
from comparison.reading.report import write_report
from comparison.running.runner import run_study
from comparison.running.store import ResultStore
from comparison.running.study import Profile, StudyError, build

ray = pytest.importorskip("ray", reason="the ray extra is not installed (make setup installs it)")
from comparison.running.ray_executor import RayExecutor  # noqa: E402 - needs ray

ROOT = Path(__file__).resolve().parents[1]
AGENT = str(Path(sys.executable).with_name("agent"))
RAY = str(Path(sys.executable).with_name("ray"))
EXACT = {"threads": 1, "memory_gib": 2.0, "latency": "none"}  # on-board limits, no wall time in the physics


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """One two-CPU Ray head on 127.0.0.1 for the module; this process is connected to it as a driver."""
    temp = Path(f"/tmp/lso-ray-{os.getpid()}")  # short: Ray's socket paths must fit in 107 bytes
    log = tmp_path_factory.mktemp("ray") / "head.log"
    port = _free_port()
    # Ray 2.61 starts clusters with token authentication on: the head, its workers, this driver and
    # the `agent compare` processes the tests start all read the token from the environment (a
    # secret: never written to a file), as a user's cluster would from `ray get-auth-token`.
    saved_token = os.environ.get("RAY_AUTH_TOKEN")
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    head = subprocess.Popen([RAY, "start", "--head", "--block", "--port", str(port), "--node-ip-address", "127.0.0.1",
                             "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats",
                             "--dashboard-agent-listen-port", str(_free_port()), "--temp-dir", str(temp)],
                            stdout=open(log, "w"), stderr=subprocess.STDOUT, env=env, start_new_session=True)
    deadline = time.monotonic() + 180
    while "block forever" not in log.read_text():
        if head.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"ray start --head did not come up:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)
    address = f"127.0.0.1:{port}"
    ray.init(address=address, log_to_driver=False, logging_level="WARNING")
    yield address
    ray.shutdown()
    head.send_signal(signal.SIGTERM)  # `ray start --block` stops the node's processes it started
    try:
        head.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(head.pid, signal.SIGKILL)
        head.wait()
    shutil.rmtree(temp, ignore_errors=True)
    if saved_token is None:
        os.environ.pop("RAY_AUTH_TOKEN", None)
    else:
        os.environ["RAY_AUTH_TOKEN"] = saved_token


def _records(path: Path) -> list[dict]:
    return [json.loads(ln) for ln in path.read_text().splitlines()] if path.exists() else []


@pytest.mark.slow
def test_ray_flies_the_same_episodes_as_the_local_executor(cluster, tmp_path):
    study = build({"name": "same", "models": ["smollm2-135m"], "strategies": ["compact"],
                   "baselines": ["naive", "predictive", "lambert"], "scenarios": ["pe1_e1_i3", "pe1_e2_i3"],
                   "seeds": 2, "profiles": {"exact": EXACT}, "profile": "exact",
                   "env": {"episode_timeout": 20.0}}, "same.toml")
    study.jobs = [j for j in study.jobs if j.policy or (j.scenario, j.seed) == ("pe1_e1_i3", 0)]  # one model episode
    assert len(study.jobs) == 13
    on_ray = run_study(study, tmp_path / "ray", executor=RayExecutor(cluster)).records()
    local = run_study(study, tmp_path / "local").records()

    assert set(on_ray) == set(local) == {j.key for j in study.jobs}
    assert all(r["status"] == "ok" for r in [*on_ray.values(), *local.values()]), \
        [r.get("error") for r in on_ray.values() if r["status"] != "ok"]
    nodes = {n["NodeID"] for n in ray.nodes()}
    for key, rec in on_ray.items():
        assert rec["executor"]["executor"] == "ray" and rec["ray"]["node_id"] in nodes
        assert rec["ray"]["assigned"]["CPU"] == 1.0 and rec["ray"]["assigned"]["memory"] == 2 * 2**30
        assert rec["cores"] and len(rec["cores"]) == 1 and rec["environment"]["host"] == socket.gethostname()
        assert (tmp_path / "ray" / rec["transcript"]).is_file()  # transcripts land in the driver's folder
        if rec["job"]["policy"]:  # deterministic: the same episode to the last bit
            assert rec["result"]["closest_approach"] == local[key]["result"]["closest_approach"], key
        else:
            assert rec["result"]["decisions"] == local[key]["result"]["decisions"] > 0
    write_report(tmp_path / "ray")
    write_report(tmp_path / "local")
    found = differences(tmp_path / "ray", tmp_path / "local")  # every results.csv column but timings
    assert [d for d in found if not d.startswith("smollm2")] == []
    assert differences(tmp_path / "ray", ROOT / "results" / "baselines")[:1] != []  # it does see other rows


def _study_file(tmp_path: Path, **extra: str) -> Path:
    lines = ['name = "resume"', 'scenarios = ["pe1_e1_i3", "pe1_e2_i3"]', 'baselines = ["naive", "predictive"]',
             "seeds = 4", 'profile = "exact"', *(f"{k} = {v}" for k, v in extra.items()),
             "[profiles.exact]", 'latency = "none"', "[env]", "episode_timeout = 60.0"]
    path = tmp_path / "resume.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_driver_killed_mid_study_on_ray_resumes_with_nothing_twice_and_nothing_lost(cluster, tmp_path):
    study_file = _study_file(tmp_path, executor='"ray"')  # the study file asks for Ray; --address says which
    out = tmp_path / "killed"
    cmd = [AGENT, "compare", str(study_file), "--address", cluster, "--out", str(out), "--batch-size", "2",
           "--workers", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    results = out / "results.jsonl"
    deadline = time.monotonic() + 300
    while len(_records(results)) < 3:
        assert proc.poll() is None and time.monotonic() < deadline, "the study ended before the kill"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver, as a power cut would; its tasks are Ray's to end
    proc.wait()
    before = _records(results)
    assert 3 <= len(before) < 16, "the kill should land mid-study"

    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    raw = _records(results)
    assert raw[:len(before)] == before  # what was written stays as it was
    keys = [r["key"] for r in raw]
    assert len(keys) == len(set(keys)) == 16 and all(r["status"] == "ok" for r in raw)  # nothing twice, none lost
    clean = run_study(build({"name": "resume", "scenarios": ["pe1_e1_i3", "pe1_e2_i3"],
                             "baselines": ["naive", "predictive"], "seeds": 4, "profiles": {"exact": {"latency": "none"}},
                             "profile": "exact", "env": {"episode_timeout": 60.0}}, "x"), tmp_path / "clean").records()
    resumed = ResultStore(results).records()
    assert set(resumed) == set(clean)
    for key in clean:
        assert resumed[key]["result"]["closest_approach"] == clean[key]["result"]["closest_approach"], key


@pytest.mark.slow
def test_a_ray_task_killed_mid_batch_is_error_rows_and_the_study_goes_on(cluster, tmp_path):
    study = build({"name": "taskkill", "models": ["smollm2-135m"], "strategies": ["compact"], "baselines": ["naive"],
                   "scenarios": ["pe1_e1_i3"], "seeds": 2, "profiles": {"exact": EXACT}, "profile": "exact",
                   "env": {"episode_timeout": 60.0}}, "taskkill.toml")
    transcripts = tmp_path / "transcripts"
    killed: dict[str, object] = {}

    def kill_the_task_mid_second_episode(done: int, total: int, record: dict | None) -> None:
        if killed or not record or not record["job"]["model"]:
            return
        second = next(transcripts.glob("smollm2*__1.jsonl"), None) if transcripts.exists() else None
        deadline = time.monotonic() + 300
        while second is None or '"type": "decision"' not in second.read_text():
            assert time.monotonic() < deadline, "the second model episode never started"
            time.sleep(0.05)
            second = next(transcripts.glob("smollm2*__1.jsonl"), None)
        task = psutil.Process(record["worker_pid"]).parent()  # the Ray worker running the batch's task
        killed["task"] = " ".join(task.cmdline())
        task.kill()

    records = run_study(study, tmp_path, batch_size=2, executor=RayExecutor(cluster, workers=1),
                        on_progress=kill_the_task_mid_second_episode).records()
    assert "ray::run_on_node" in killed["task"] or "default_worker.py" in killed["task"], killed
    by_seed = {(r["job"]["policy"] or "model", r["job"]["seed"]): r for r in records.values()}
    assert by_seed[("model", 0)]["status"] == "ok"
    assert by_seed[("model", 1)]["status"] == "error" and "Ray task failed" in by_seed[("model", 1)]["error"]
    assert by_seed[("naive", 0)]["status"] == by_seed[("naive", 1)]["status"] == "ok"  # the study went on
    assert len(records) == 4 == len(_records(tmp_path / "results.jsonl"))


def test_a_model_the_node_cannot_have_is_an_error_row_that_says_so(cluster, tmp_path):
    study = build({"name": "missing", "models": [{"name": str(tmp_path / "nowhere.gguf"), "backend": "llamacpp"}],
                   "strategies": ["compact"], "scenarios": ["pe1_e1_i3"], "seeds": 1, "profile": "onboard"}, "m.toml")
    (rec,) = run_study(study, tmp_path / "out", executor=RayExecutor(cluster)).records().values()
    assert rec["status"] == "error" and f"nowhere.gguf is not on {socket.gethostname()}" in rec["error"]


def test_a_profile_no_node_can_hold_names_what_it_asks_for(cluster):
    huge = Profile("huge", threads=64, memory_gib=1.0, n_ctx=2048, latency="none")
    with pytest.raises(StudyError, match="no node of the Ray cluster has 64 CPUs and 1 GiB"):
        RayExecutor(cluster).slots(huge)


def test_without_ray_the_ray_executor_is_one_line_naming_the_extra(tmp_path):
    shadow = tmp_path / "noray" / "ray"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError(\"No module named 'ray'\")\n")
    study_file = _study_file(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(shadow.parent)}
    run = subprocess.run([AGENT, "compare", str(study_file), "--executor", "ray", "--out", str(tmp_path / "o")],
                         cwd=ROOT, capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 2 and run.stderr.strip().splitlines() == [
        "error: the ray executor needs Ray: pip install -e '.[ray]' (make setup installs it)"]
    assert not (tmp_path / "o" / "results.jsonl").exists()


def test_an_address_where_no_cluster_answers_is_one_line_at_once(tmp_path):
    port = _free_port()  # nothing listens there
    run = subprocess.run([AGENT, "compare", str(_study_file(tmp_path)), "--address", f"127.0.0.1:{port}",
                          "--out", str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert f"error: --address 127.0.0.1:{port}: no Ray cluster answers there" in run.stderr.splitlines()[-1]



BOUND = """
import json, psutil, socket, time
from comparison.running.ray_executor import RayExecutor
probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
try:  # the address this machine would show the network (how Ray picks a node's address)
    probe.connect(("8.8.8.8", 80))
    outside = probe.getsockname()[0]
except OSError:
    outside = None
ex = RayExecutor()  # no address: the private cluster a study starts
ray = ex._connect()
time.sleep(1)
me = psutil.Process()
listening = set()
for p in [me, *me.children(recursive=True)]:
    try:
        listening |= {(p.name(), c.laddr.ip) for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}
    except psutil.Error:
        pass
print(json.dumps({"outside": outside, "gcs": ray.get_runtime_context().gcs_address, "listening": sorted(listening)}))
ex.close()
"""
# Under `make test` the suite's namespace has loopback alone, where Ray would pick 127.0.0.1 anyway:
# the probe gets a nested namespace with an address of its own (a veth pair, both ends inside, so
# it reaches nothing), as a machine on a network has.
WITH_ADDRESS = ("ip link set lo up && ip link add v0 type veth peer name v1 && ip addr add 192.0.2.9/24 dev v0 && "
                "ip link set v0 up && ip link set v1 up && ip route add default dev v0 || exit 97; "
                'exec "$0" -c "$LSO_PROBE"')


def _loopback(ip: str) -> bool:
    addr = ipaddress.ip_address(ip)
    return addr.is_loopback or bool(getattr(addr, "ipv4_mapped", None) and addr.ipv4_mapped.is_loopback)


def test_the_private_cluster_listens_on_loopback_only():
    """Its GCS, raylet and workers bind 127.0.0.1, not the node's address nor every interface (`::`):
    nothing on the network can reach the cluster a study starts. In a fresh process: this module's
    fixture connects this one to another cluster."""
    env = {k: v for k, v in os.environ.items() if k != "RAY_AUTH_TOKEN"}  # its own token, as a user's private run
    env.update(RAY_USAGE_STATS_ENABLED="0", LSO_PROBE=BOUND)
    proc = None
    if os.geteuid() == 0 and shutil.which("unshare") and shutil.which("ip"):
        proc = subprocess.run(["unshare", "-n", "sh", "-c", WITH_ADDRESS, sys.executable], capture_output=True,
                              text=True, timeout=300, cwd=ROOT, env=env)
    if proc is None or proc.returncode == 97:  # no namespace to be had: this machine's own addresses
        proc = subprocess.run([sys.executable, "-c", BOUND], capture_output=True, text=True, timeout=300, cwd=ROOT,
                              env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    if seen["outside"] is None or _loopback(seen["outside"]):
        pytest.skip("no address but loopback here: Ray would pick 127.0.0.1 whatever the executor asks")
    assert seen["gcs"].startswith("127.0.0.1:")
    names = {name for name, _ in seen["listening"]}
    assert {"gcs_server", "raylet"} <= names
    assert [(n, ip) for n, ip in seen["listening"] if not _loopback(ip)] == []


def test_what_a_ray_task_is_handed_carries_no_credential_of_any_shape(cluster, monkeypatch):
    """A task's arguments sit in the cluster's object store, its logs and dashboards: `start` hands Ray
    the batch with every credential shape redacted (a registered key's value, a bearer header, an
    `sk-` key, URL credentials and query keys), the rest of the batch as it was."""
    import comparison.running.ray_executor as rx
    import backends.secrets as sec

    handed = []

    class Task:  # what `_remote()` returns: `.options(**resources).remote(spec)`
        def options(self, **_):
            return self

        def remote(self, spec):
            handed.append(spec)
            return iter(())

    monkeypatch.setenv("SOME_SERVICE_KEY", "MY-OWN-KEY-42")
    monkeypatch.setattr(sec, "_REGISTERED", sec._REGISTERED | {"SOME_SERVICE_KEY"})
    monkeypatch.setattr(rx, "_remote", lambda: Task())
    planted = {"base_url": "https://user:pa55word@llm.example/v1?api_key=QUERYKEY123",
               "headers": "Authorization: Bearer abc.def-123456789", "note": "sk-proj-AbCdEf0123456789xyz",
               "env": {"token": "MY-OWN-KEY-42"}}
    profile = {"name": "onboard", "threads": 1, "memory_gib": 2.0, "n_ctx": 2048, "latency": "none"}
    spec = {"jobs": [{"key": "k1", "profile": profile, "model": planted}], "out_dir": "/tmp/x", "study": "s"}
    executor = RayExecutor(address=cluster)
    executor.start(0, spec)
    assert len(handed) == 1
    text = json.dumps(handed[0])
    assert [s for s in ("pa55word", "QUERYKEY123", "abc.def-123456789", "sk-proj-AbCdEf0123456789xyz",
                        "MY-OWN-KEY-42") if s in text] == []
    assert handed[0]["jobs"][0]["profile"] == profile and handed[0]["study"] == "s"
    assert "llm.example/v1" in handed[0]["jobs"][0]["model"]["base_url"]
