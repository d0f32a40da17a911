"""The learner's factors, shared with the dashboard worker, leave nothing behind however a session ends.

The block has no name (``gpc.gp.SharedFactor``: a memfd), so nothing can be left in /dev/shm; what must hold is
that no process maps it once the processes that used it are gone or have dropped the learner.
"""

import gc
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import gpc
from gpc.envs import ENVS
from teachers import OracleTeacher
from viz.worker import SHARES_FACTORS, BackgroundDashboard, DashboardOptions

pytestmark = [
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="memfd and /proc are Linux's"),
    pytest.mark.skipif(not SHARES_FACTORS, reason="factors are shared on x86-64 only"),
]

BLOCK = "memfd:gpc-factor"


def maps_block(pid) -> bool:
    """Whether process ``pid`` maps a shared factor (False once it has exited, a zombie included)."""
    try:
        return BLOCK in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def shm() -> set[str]:
    """The named segments in /dev/shm, but semaphores: other processes on the machine make and drop those (a session
    makes none: its pipe is an os.pipe)."""
    names = os.listdir("/dev/shm") if os.path.isdir("/dev/shm") else []
    return {name for name in names if not name.startswith("sem.")}


def wait_until(condition, timeout=30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


def test_an_exception_in_the_session_leaves_no_block_behind(tmp_path):
    before = shm()
    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    worker = BackgroundDashboard(ENVS["pendulum"], DashboardOptions(save=tmp_path / "s.rrd", live=True))
    pids = []

    class Failing(OracleTeacher):
        def advise(self, state, action):
            self.calls = getattr(self, "calls", 0) + 1
            if self.calls == 2:
                pids.append(self.worker._process.pid)
            if self.calls > 60:
                raise RuntimeError("the teacher fell over")
            return super().advise(state, action)

    teacher = Failing(OracleTeacher.for_env("pendulum", env).reference, env.action_space.low, env.action_space.high,
                      feedback_rate=0.5, seed=0)
    teacher.worker = worker
    with pytest.raises(RuntimeError, match="fell over"):
        gpc.teach(env, learner, teacher, 3, seed=0, observers=[worker], fps=500)
    env.close()
    assert worker.shared and pids and not maps_block(pids[0])  # the worker has ended
    assert maps_block(os.getpid())  # the learner still holds its factors
    del learner, worker, teacher
    gc.collect()
    assert not maps_block(os.getpid()) and shm() == before


SESSION = textwrap.dedent("""
    import sys
    from pathlib import Path

    import gpc
    from gpc.envs import ENVS
    from teachers import OracleTeacher
    from viz.worker import BackgroundDashboard, DashboardOptions

    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    worker = BackgroundDashboard(ENVS["pendulum"], DashboardOptions(save=Path(sys.argv[1]), live=True))

    class Announce(gpc.Observer):
        def on_step(self, event):
            if event.step == 20:
                print(worker._process.pid, flush=True)

    teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.3, seed=0)
    gpc.teach(env, learner, teacher, 100, seed=0, observers=[worker, Announce()], fps=100)
""")


@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGKILL])
def test_ctrl_c_or_a_killed_loop_leaves_no_block_behind(tmp_path, how):
    """Ctrl-C ends the session and its worker; SIGKILL ends the loop at once and the worker, orphaned, closes
    the recording and ends too. Either way no process maps the factors afterwards, and /dev/shm is unchanged."""
    before = shm()
    proc = subprocess.Popen([sys.executable, "-c", SESSION, str(tmp_path / "s.rrd")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        worker = int(proc.stdout.readline())
        assert maps_block(proc.pid) and maps_block(worker)  # shared while the session runs
        proc.send_signal(how)
        proc.wait(timeout=60)
        assert wait_until(lambda: not maps_block(worker)), "the worker still maps the factors"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -how or (how == signal.SIGINT and proc.returncode == 1), proc.stderr.read()[-2000:]
    assert shm() == before
