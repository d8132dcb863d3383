"""The Ray job driver: one command line run as a Ray task on whichever node Ray picks.

    python -m collab.ray.job --address HOST:PORT [--num-cpus K] [--num-gpus G] \\
        [--env KEY=VALUE ...] [--cwd DIR] -- COMMAND [ARG ...]

collabd's Ray runner (`collab_trainer::RayRunner`) starts this driver for each job under the
same supervision as a local job (timeout, retries with backoff, per-attempt logs, cancel
kills its process group). The driver connects to the cluster and submits one task
(``num_cpus=K``, no Ray retry: retrying is the runner's) that

- says where it runs (node id, address, host, pid): the driver writes it to its stderr as
  ``collab.ray.job: running on Ray node ...``, the job log's record of where it ran;
- starts COMMAND in its own session on that node (``--env`` added to the node's environment,
  in ``--cwd`` when the node has that folder), with a guard process that kills COMMAND's
  whole process group as soon as the task's worker ends for any reason (its pipe closes);
- sends back COMMAND's stdout and stderr lines as they come (a streaming generator), which
  the driver writes to its own stdout and stderr, so ``--progress-json`` lines reach the
  runner unchanged;
- returns COMMAND's exit status, with which the driver exits (a signal N: 128 + N).

When the driver dies (a cancel or timeout kills its group, or collabd's machine goes), Ray
ends the job's workers, the guard sees its pipe close and kills COMMAND's group. A SIGTERM or
SIGINT to the driver cancels the task first (``ray.cancel(force=True)``). Exit status 2: bad
arguments; 3: no cluster at the address or no ``ray``; 4: the task was lost (its worker or
node died).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator, Sequence

from . import RayUnavailable, connect

PREFIX = "collab.ray.job"

# Forks away from the worker (Ray kills a worker's child processes when it exits, and would
# take the guard with it) into its own session, blocks until the task's worker closes the
# pipe (it ended, however), then kills COMMAND's process group.
_GUARD = (
    "import os, signal, sys\n"
    "if os.fork():\n    os._exit(0)\n"
    "os.setsid()\n"
    "sys.stdin.buffer.read()\n"
    "try:\n    os.killpg(int(sys.argv[1]), signal.SIGKILL)\n"
    "except OSError:\n    pass\n"
)


def _pipe_lines(stream, name: str, out: list, lock: threading.Lock, wake: threading.Event) -> None:
    for raw in iter(stream.readline, b""):
        with lock:
            out.append((name, raw.decode("utf-8", errors="replace").rstrip("\n")))
        wake.set()
    with lock:
        out.append((name, None))
    wake.set()


def run_command(argv: Sequence[str], env: dict[str, str], cwd: str | None) -> Iterator[tuple]:
    """The Ray task (a generator): ``("node", {...})``, then ``("lines", [(stream, line)])``
    batches, then ``("exit", status)``."""
    import socket

    import ray

    ctx = ray.get_runtime_context()
    here = cwd if cwd and os.path.isdir(cwd) else None
    yield ("node", {
        "node_id": ctx.get_node_id(),
        "node_ip": ray.util.get_node_ip_address(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "cwd": here or os.getcwd(),
        "cwd_missing": bool(cwd) and here is None,
    })
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **env}
    r, w = os.pipe()  # the guard's: only this worker holds the write end (close_fds)
    proc = None
    try:
        try:
            proc = subprocess.Popen(list(argv), env=full_env, cwd=here, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
            subprocess.run([sys.executable, "-c", _GUARD, str(proc.pid)], stdin=r, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, check=True)
        finally:
            os.close(r)
        lines: list = []
        lock = threading.Lock()
        wake = threading.Event()
        readers = [threading.Thread(target=_pipe_lines, args=(s, n, lines, lock, wake), daemon=True)
                   for s, n in ((proc.stdout, "stdout"), (proc.stderr, "stderr"))]
        for t in readers:
            t.start()
        open_streams = 2
        while open_streams:
            wake.wait()
            wake.clear()
            with lock:
                batch, lines[:] = list(lines), []
            open_streams -= sum(1 for _, line in batch if line is None)
            batch = [(n, line) for n, line in batch if line is not None]
            if batch:  # what arrived while the last batch was sent goes as one message
                yield ("lines", batch)
        status = proc.wait()
        yield ("exit", status)
    finally:
        os.close(w)  # the guard kills what is left of the group, then exits
        if proc is not None and proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except OSError:
                pass
            proc.wait()


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m collab.ray.job", description=__doc__.split("\n\n")[0])
    p.add_argument("--address", required=True, help="the Ray cluster: HOST:PORT of its GCS")
    p.add_argument("--num-cpus", type=float, default=1.0, help="CPUs the task holds (default 1)")
    p.add_argument("--num-gpus", type=float, default=0.0,
                   help="GPUs the task holds (default 0: Ray then hides the node's GPUs from it)")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="added to the task's environment")
    p.add_argument("--cwd", default=None, help="run the command here (default: the driver's working directory)")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARG ...]")
    a = p.parse_args(argv)
    if a.command and a.command[0] == "--":
        a.command = a.command[1:]
    if not a.command:
        p.error("no command: give it after --")
    if a.num_cpus < 0 or a.num_gpus < 0:
        p.error("--num-cpus and --num-gpus must be >= 0")
    env = {}
    for item in a.env:
        k, sep, v = item.partition("=")
        if not sep or not k:
            p.error(f"--env {item!r}: expected KEY=VALUE")
        env[k] = v
    a.env = env
    return a


def _say(msg: str) -> None:
    print(f"{PREFIX}: {msg}", file=sys.stderr, flush=True)


class _Stop(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def main(argv: Sequence[str] | None = None) -> int:
    a = _parse(sys.argv[1:] if argv is None else argv)
    try:
        ray = connect(a.address, what=f"--address {a.address}")
    except RayUnavailable as e:
        _say(f"error: {e}")
        return 3
    from ray.exceptions import RayError, RayTaskError

    # A task asking for more CPUs than any node has would wait for ever: ask for what the
    # largest node has.
    cpus = a.num_cpus
    biggest = max((n.get("Resources", {}).get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=0.0)
    if cpus > biggest:
        _say(f"--num-cpus {cpus:g}: the largest node has {biggest:g} CPUs; asking for {biggest:g}")
        cpus = biggest
    # By reference (the worker imports collab.ray.job), not this __main__'s copy by value.
    from collab.ray.job import run_command as body

    task = ray.remote(num_cpus=cpus, num_gpus=a.num_gpus, max_retries=0, num_returns="streaming")(body)
    gen = task.remote(a.command, a.env, a.cwd or os.getcwd())

    # The task's output is taken in a thread: the main thread stays where a signal handler
    # runs at once (a wait on the generator in Ray's core would hold it off).
    out: dict = {}
    done = threading.Event()

    def consume() -> None:
        try:
            for ref in gen:
                kind, value = ray.get(ref)
                if kind == "node":
                    _say(f"running on Ray node {value['node_id']} ({value['node_ip']}, host {value['host']}, "
                         f"worker pid {value['pid']}) of the cluster at {a.address}: {' '.join(a.command)}")
                    if value["cwd_missing"]:
                        _say(f"warning: the node has no {a.cwd}; running in {value['cwd']}")
                elif kind == "lines":
                    for stream, line in value:
                        print(line, file=sys.stdout if stream == "stdout" else sys.stderr)
                    sys.stdout.flush()
                    sys.stderr.flush()
                elif kind == "exit":
                    out["status"] = value
        except BaseException as e:  # reported by the main thread
            out["error"] = e
        finally:
            done.set()

    def stop(signum, _frame):
        raise _Stop(signum)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    reader = threading.Thread(target=consume, name="ray-task-output", daemon=True)
    reader.start()
    try:
        while not done.wait(1.0):
            pass
    except _Stop as e:
        _say(f"{e}: cancelling the task")
        ray.cancel(gen, force=True)
        done.wait(30.0)  # the task's end (its worker is killed; the guard kills the command's group)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(128 + e.signum)
    err = out.get("error")
    if isinstance(err, RayTaskError):
        _say(f"the task failed: {err}")
        return 4
    if isinstance(err, RayError):
        _say(f"the task was lost ({type(err).__name__}): {err}")
        return 4
    if err is not None:
        raise err
    status = out.get("status")
    if status is None:
        _say("the task ended without an exit status")
        return 4
    if status < 0:
        _say(f"the command was killed by signal {-status}")
        return 128 - status
    return status


if __name__ == "__main__":
    sys.exit(main())
