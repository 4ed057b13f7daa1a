"""``acp_gpu.train``: the training of ``acp-gpu train`` (the Rust trainer) called from Python."""

import json
import math
import os
import pathlib
import threading
import time
from dataclasses import dataclass, field

from . import _native

# How often the progress callback's tail looks at OUT/log.jsonl, in seconds.
_POLL_S = 0.1


def _mean_std(values):
    """Mean and sample standard deviation (0 for fewer than two), as the closing table prints."""
    n = len(values)
    if n == 0:
        return 0.0, 0.0
    m = sum(float(v) for v in values) / n
    if n < 2:
        return m, 0.0
    return m, math.sqrt(sum((float(v) - m) ** 2 for v in values) / (n - 1))


@dataclass
class TrainRow:
    """One row of the closing table: a policy on the trainer's evaluation episodes."""

    policy: str
    episodes: int
    acs: float
    acs_std: float
    fairness: float
    fairness_std: float
    failed: float
    """Share of failed episodes, in [0, 1]."""
    lost: float
    ret: float
    ret_std: float
    per_episode: dict = field(repr=False, default_factory=dict)
    """The per-episode lists by key: ``acs``, ``fairness``, ``failed``, ``lost``, ``return``, ``seed``."""

    @classmethod
    def _of(cls, policy, eps):
        acs, acs_sd = _mean_std(eps["acs"])
        fair, fair_sd = _mean_std(eps["fairness"])
        ret, ret_sd = _mean_std(eps["return"])
        lost, _ = _mean_std(eps["lost"])
        n = len(eps["acs"])
        failed = sum(bool(f) for f in eps["failed"]) / max(n, 1)
        return cls(policy, n, acs, acs_sd, fair, fair_sd, failed, lost, ret, ret_sd, eps)


@dataclass
class TrainResult:
    """What ``acp_gpu.train`` did: the run directory, its ``best.safetensors`` and the closing
    table (``rows``: ``trained`` first, then each baseline; ``table``: the text the CLI prints)."""

    run_dir: pathlib.Path
    best_path: pathlib.Path
    iterations: int
    """``iterations`` as asked (or the config's default)."""
    iterations_done: int
    seconds: float
    best_score: float
    rows: list
    table: str = field(repr=False)

    @property
    def trained(self):
        """The ``trained`` row of the closing table (the best checkpoint)."""
        return self.rows[0]

    @property
    def baselines(self):
        """The baseline rows of the closing table, by policy name."""
        return {r.policy: r for r in self.rows[1:]}

    def policy(self, env, safety=None):
        """``Baseline(best_path, env, safety)``: the best checkpoint flying ``env``."""
        return _native.Baseline(str(self.best_path), env, safety)

    def load_actor(self):
        """The best checkpoint's actor as a PyTorch module (``acp_gpu.load_actor``)."""
        from .actor import load_actor

        return load_actor(str(self.best_path))


def _result(d):
    return TrainResult(
        run_dir=pathlib.Path(d["run_dir"]),
        best_path=pathlib.Path(d["best_path"]),
        iterations=d["iterations"],
        iterations_done=d["iterations_done"],
        seconds=d["seconds"],
        best_score=d["best_score"],
        rows=[TrainRow._of(name, eps) for name, eps in d["rows"]],
        table=d["table"],
    )


class _LogTail:
    """The complete lines of OUT/log.jsonl not yet delivered (the trainer rewrites the file
    atomically, so each read sees a whole file)."""

    def __init__(self, path):
        self.path = path
        self.done = 0
        # A log already there (a run stopped before its first checkpoint, which the trainer
        # starts again, or a run it refuses) is not this call's: wait until it changes.
        self.stale = self._read()

    def _read(self):
        try:
            return self.path.read_text()
        except (OSError, UnicodeDecodeError):  # not written yet
            return None

    def new_lines(self):
        text = self._read()
        if text is None or text == self.stale:
            return []
        self.stale = None
        lines = text.split("\n")[:-1]  # the part after the last newline is not complete
        if len(lines) < self.done:  # a fresh start rewrote the log
            self.done = 0
        new = lines[self.done :]
        self.done = len(lines)
        return [json.loads(line) for line in new if line.strip()]


def train(
    config=None,
    overrides=None,
    out="runs/train",
    algo="ppo",
    envs=512,
    iterations=None,
    seed=0,
    pretrain=True,
    backend="cpu",
    progress=None,
    arch="transformer",
    init=None,
):
    """Trains as ``acp-gpu train`` does, with the same arguments, into the run directory ``out``
    (OUT/config.toml, OUT/log.jsonl, OUT/checkpoints/, OUT/best.safetensors): the same run,
    byte for byte, as the command line with ``--config config --set key=value ... --out out
    --algo algo --envs envs --iterations iterations --seed seed --pretrain on|off --backend
    backend``. Returns a :class:`TrainResult` (``result.policy(env)`` flies the best checkpoint).

    ``overrides``: a dict of config keys, as ``VecEnv``'s. ``iterations=None``: the config's
    default budget. ``progress``: called with each new line of OUT/log.jsonl as a dict, in
    order, from the calling thread, while the trainer runs on another thread without the GIL.

    A bad argument or override, or an ``out`` that already holds a run, raises ``ValueError``
    with the trainer's message (before anything in ``out`` changes). Ctrl-C does not stop a
    training in progress: the KeyboardInterrupt arrives when it ends (stop a long run by
    running it as ``acp-gpu train`` instead, which checkpoints on Ctrl-C and resumes). An
    exception raised by ``progress`` stops the callbacks, not the training: it is raised when
    the training ends.
    """
    kwargs = dict(
        config=None if config is None else os.fspath(config),
        overrides=overrides,
        out=os.fspath("runs/train" if out is None else out),
        algo=algo,
        envs=envs,
        iterations=iterations,
        seed=seed,
        pretrain=pretrain,
        backend=backend,
        arch=arch,
        init=None if init is None else os.fspath(init),
    )
    if progress is None:
        return _result(_native.train(**kwargs))

    outcome = {}

    def run():
        try:
            outcome["result"] = _native.train(**kwargs)
        except BaseException as e:  # handed to the calling thread
            outcome["error"] = e

    tail = _LogTail(pathlib.Path(kwargs["out"]) / "log.jsonl")
    worker = threading.Thread(target=run, name="acp_gpu.train", daemon=True)
    worker.start()
    callback_error = None
    interrupted = None
    while True:
        try:
            alive = worker.is_alive()
            if callback_error is None and interrupted is None and "error" not in outcome:
                try:
                    for line in tail.new_lines():
                        progress(line)
                except Exception as e:
                    callback_error = e
            if not alive:
                break
            worker.join(_POLL_S)
        except KeyboardInterrupt as e:
            # As without a callback: the training goes on to its end, then this is raised.
            interrupted = e
    if interrupted is not None:
        raise interrupted
    if "error" in outcome:
        raise outcome["error"]
    if callback_error is not None:
        raise callback_error
    return _result(outcome["result"])
