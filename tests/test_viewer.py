"""The viewer modes from the command line: serve's lifetime, bind address and ports; spawn without a display."""

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from gpc.app.sinks import ViewerProcess


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listeners(port: int) -> list[str]:
    out = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True).stdout
    return [line.split()[3] for line in out.splitlines() if line.strip()]


def gpc(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "gpc", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kwargs)


@pytest.mark.skipif(subprocess.run(["which", "ss"], capture_output=True).returncode != 0, reason="needs ss")
@pytest.mark.parametrize("inherited", [signal.SIG_DFL, signal.SIG_IGN], ids=["sigint-default", "sigint-ignored"])
def test_serve_binds_localhost_and_keeps_serving_until_ctrl_c(tmp_path, inherited):
    """Also when gpc starts with SIGINT ignored, as a script's background job does; the viewer is held to
    --memory-limit (one case) or to the default share of this machine's memory."""
    from viz.memory import default_memory_limit

    port, web = free_port(), free_port()
    limit = ["--memory-limit", "512MiB"] if inherited == signal.SIG_DFL else []
    # PYTHONFAULTHANDLER: should gpc not stop, SIGABRT makes it print every thread's stack for the failure.
    proc = gpc("teach", "pendulum", "--episodes", "1", "--viewer", "serve", "--port", str(port), "--web-port",
               str(web), "--quiet", "--no-record", *limit, cwd=tmp_path,
               env={**os.environ, "PYTHONFAULTHANDLER": "1"},
               preexec_fn=lambda: signal.signal(signal.SIGINT, inherited))
    deadline = time.monotonic() + 90
    lines = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        lines.append(line)
        if "goes on serving" in line or proc.poll() is not None:
            break
    assert "goes on serving" in lines[-1], "".join(lines)
    time.sleep(0.5)
    assert proc.poll() is None  # the session is over, the server is not
    assert listeners(port) == [f"127.0.0.1:{port}"] and listeners(web) == [f"127.0.0.1:{web}"]
    assert urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=5).status == 200
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    commands = [Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0") for c in children]
    [viewer] = [c for c in commands if str(port).encode() in c]
    at = viewer.index(b"--server-memory-limit")
    assert viewer[at + 1].decode() == ("512MiB" if limit else default_memory_limit())
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)  # reading both pipes: a full one must not be what holds gpc
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        _, err = proc.communicate(timeout=30)
        pytest.fail("gpc did not stop within 60 s of Ctrl-C; its threads:\n" + err[-8000:])
    assert proc.returncode == 0, err
    time.sleep(0.5)
    assert listeners(port) == [] and listeners(web) == []


@pytest.mark.parametrize("command", [("teach", "pendulum"), ("screenshot", "none.rrd")])
def test_a_memory_limit_that_is_not_one_is_one_line_and_exit_2(tmp_path, command):
    for value, said in (("lots", "such as 4GiB"), ("10MB", "at least 64MiB"), ("0%", "over 0 %")):
        proc = gpc(*command, "--memory-limit", value, "--no-record" if command[0] == "teach" else "--at=1",
                   cwd=tmp_path)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 2 and said in err and "--memory-limit" in err and "Traceback" not in err, err


def test_a_busy_port_is_one_line_and_exit_2(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = gpc("teach", "pendulum", "--episodes", "1", "--viewer", "serve", "--port", str(port), "--quiet",
                   "--no-record", cwd=tmp_path)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"port {port}" in lines[0] and "--port" in lines[0], err


def test_spawn_without_a_display_is_one_line_and_exit_2(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = gpc("teach", "pendulum", "--episodes", "1", "--viewer", "spawn", "--quiet", "--no-record", cwd=tmp_path,
               env=env)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no display" in lines[0] and "--viewer serve" in lines[0], err


def test_the_viewer_process_stops_with_its_children():
    viewer = ViewerProcess("serve", port=free_port(), web_port=free_port()).start()
    assert viewer.alive()
    viewer.stop()
    assert not viewer.alive() and listeners(viewer.port) == []


def test_a_spawned_viewer_does_not_hold_gpcs_output(tmp_path):
    """Under a virtual display: `gpc teach ... --viewer spawn | tail` ends with the session; the viewer stays."""
    import shutil

    if not (shutil.which("Xvfb") and Path("/usr/share/vulkan/icd.d").exists()):
        pytest.skip("needs Xvfb and a Vulkan driver")
    display = f":{50 + os.getpid() % 40}"
    xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", "1280x800x24"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    port = free_port()
    try:
        time.sleep(1.0)
        proc = gpc("teach", "pendulum", "--episodes", "1", "--viewer", "spawn", "--port", str(port), "--quiet",
                   "--no-record", cwd=tmp_path, env={**os.environ, "DISPLAY": display})
        out, err = proc.communicate(timeout=120)  # returns only once nobody holds the pipe
        assert proc.returncode == 0, err
        assert "| episodes |" in out
        assert listeners(port) == [f"127.0.0.1:{port}"]  # the viewer stays open, on this machine only
    finally:
        subprocess.run(["pkill", "-f", f"rerun --port {port}"], check=False)
        xvfb.terminate()
        xvfb.wait(10)


def test_ctrl_c_that_reaches_another_thread_still_ends_the_wait_for_the_viewer():
    """Rerun's runtime threads can receive the signal; a wait in the main thread must still see it."""
    code = """
import signal, subprocess, threading, time
from gpc.app.sinks import ViewerProcess

signal.signal(signal.SIGINT, signal.default_int_handler)  # even if this test runs with SIGINT ignored

viewer = ViewerProcess("serve")
viewer._process = subprocess.Popen(["sleep", "30"])

def press():  # SIGINT delivered to this thread, not to the main one
    time.sleep(0.5)
    signal.pthread_kill(threading.get_ident(), signal.SIGINT)

threading.Thread(target=press).start()
try:
    viewer.wait()
except KeyboardInterrupt:
    print("interrupted")
viewer._process.kill()
"""
    started = time.monotonic()
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=20)
    assert run.stdout.strip() == "interrupted", run.stderr
    assert time.monotonic() - started < 10


def test_memory_limits_are_read_as_a_person_writes_them_and_follow_a_container(tmp_path):
    from viz.memory import available_memory, cgroup_limit, default_memory_limit, parse_memory_limit, viewer_memory_flags

    assert parse_memory_limit("4GiB") == "4096MiB" and parse_memory_limit("512MB") == "488MiB"
    assert parse_memory_limit("25%") == default_memory_limit() == f"{available_memory() // 4 >> 20}MiB"
    for bad, says in (("lots", "expected a memory limit such as 4GiB"), ("0%", "over 0 %"), ("1MiB", "at least 64MiB")):
        with pytest.raises(ValueError, match=says):
            parse_memory_limit(bad)
    assert viewer_memory_flags("serve", "2048MiB") == ["--server-memory-limit", "2048MiB"]
    assert viewer_memory_flags("spawn", "512MiB") == ["--memory-limit", "512MiB", "--server-memory-limit", "512MiB"]
    assert viewer_memory_flags("spawn", "8192MiB")[-1] == "1024MiB"  # the viewer's own server: Rerun's 1 GiB at most
    # A container's limit, as cgroup v2 and v1 state it (a v1 file without a limit holds a huge number)
    (tmp_path / "v2" / "user.slice").mkdir(parents=True)
    (tmp_path / "v2" / "user.slice" / "memory.max").write_text("2147483648\n")
    (tmp_path / "v2.cgroup").write_text("0::/user.slice\n")
    assert cgroup_limit(tmp_path / "v2.cgroup", tmp_path / "v2") == 2 << 30
    (tmp_path / "v1" / "memory" / "docker").mkdir(parents=True)
    (tmp_path / "v1" / "memory" / "docker" / "memory.limit_in_bytes").write_text("9223372036854771712\n")
    (tmp_path / "v1.cgroup").write_text("4:memory:/docker\n0::/\n")
    assert cgroup_limit(tmp_path / "v1.cgroup", tmp_path / "v1") is None
    (tmp_path / "v1" / "memory" / "docker" / "memory.limit_in_bytes").write_text("1073741824\n")
    assert cgroup_limit(tmp_path / "v1.cgroup", tmp_path / "v1") == 1 << 30


def test_the_viewers_take_their_memory_limits():
    """The web viewer's server starts with its limit; the headless viewer reports the one it was given."""
    import tempfile

    from gpc.app.sinks import rerun_executable
    from viz.memory import viewer_memory_flags

    port, web = free_port(), free_port()
    server = subprocess.Popen([rerun_executable(), "--port", str(port), "--bind", "127.0.0.1", "--serve-web",
                               "--web-viewer-port", str(web), *viewer_memory_flags("serve", "256MiB")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not listeners(web) and server.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert server.poll() is None and listeners(web), server.stderr.read().decode() if server.poll() else ""
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(10)
    if not Path("/usr/share/vulkan/icd.d").exists():
        pytest.skip("no Vulkan driver for the headless viewer")
    from rerun import Viewer

    port = free_port()
    viewer = subprocess.Popen([rerun_executable(), "--headless", "--port", str(port), "--hide-welcome-screen",
                               *viewer_memory_flags("headless", "768MiB")], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True,
                              env={**os.environ, "XDG_RUNTIME_DIR": tempfile.mkdtemp(), "RERUN_APP_ONLY": "true"})
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                settings = Viewer.connect(f"rerun+http://127.0.0.1:{port}/relay").get_settings()
                break
            except Exception:
                if viewer.poll() is not None or time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        assert settings["memory_limit"] == 768 << 20
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(10)
