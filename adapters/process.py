"""The ``exec:`` adapter: a BSDF in any language, behind a binary protocol over stdin/stdout.

Spec: ``--adapter exec:path/to/program`` (the rest of the argument is split like a shell command
line, so ``exec:'./my_test --lobe 2'`` passes arguments). The protocol, version
:data:`PROTOCOL_VERSION`, is specified in ``docs/process-protocol.md``; in short (little-endian):

- handshake: ``"BSDFCHK\\0"``, u32 version, u32 length, the material as UTF-8 JSON; the child
  answers ``"BSDFCHK\\0"``, u32 version, u32 status (0 ok, 1 material rejected, 2 other failure),
  u32 length, a UTF-8 message (its name, or why it failed);
- request: u32 op (1 sample, 2 eval, 3 pdf, 0 close), u32 reserved, u64 n, then float64 arrays
  (``wi`` n x 3 and ``u`` n x 2, or ``wi`` and ``wo`` n x 3);
- response: u32 status (0 ok, 1 error), u32 op, u64 count (n, or the message length), then the
  arrays (``wo`` n x 3, ``pdf`` n, ``weight`` n for sample; n values for eval and pdf) or the message.

Optional declarations (the protocol extension; a child that makes none behaves exactly as before):
the ready message may be the name, a NUL byte and a JSON object, e.g.
``example\\0{"sample_dimension": 3, "channels": 3, "delta": true}`` (:data:`DECLARATIONS`). Then
``u`` is n x 3, ``f`` and ``weight`` are n x C, a sample response ends with a delta flag array
(n float64, 1.0 for delta), and op 4 (``delta_probability``: ``wi`` -> n values) is available.
They become the adapter's attributes (``sample_dimension``, ``channels``, ``transmits``, ...).

A child that crashes, answers with the wrong op or size, or does not answer within the timeout
(material key ``exec_timeout`` in seconds, else ``$BSDFCHECK_EXEC_TIMEOUT``, else 60 s) gives an
:class:`~bsdfcheck.errors.AdapterError` that quotes the tail of its stderr.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import shlex
import signal
import struct
import subprocess
import tempfile
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError

PROTOCOL_VERSION = 1
MAGIC = b"BSDFCHK\x00"
OPS = {"close": 0, "sample": 1, "eval": 2, "pdf": 3, "delta_probability": 4}
HANDSHAKE_OUT = struct.Struct("<8sII")  # magic, version, json length
HANDSHAKE_IN = struct.Struct("<8sIII")  # magic, version, status, message length
HEADER = struct.Struct("<IIQ")  # op / status, reserved / op echo, n / count
DEFAULT_TIMEOUT_S = 60.0
STDERR_TAIL = 4000
MAX_MESSAGE = 1 << 20
F64 = np.dtype("<f8")
#: Keys of the material dict that configure the adapter and are not sent to the child.
LOCAL_KEYS = ("exec_timeout",)
#: Longest single wait for the child (s). A signal that the kernel hands to another thread of this process (an
#: OpenCL runtime's, a helper's) does not interrupt this thread's ``select``; Python runs its handler here (Ctrl-C
#: as ``KeyboardInterrupt``) only once the wait returns, so it returns at least this often.
WAKE_S = 0.25
#: The declarations a child may make in its ready message, and what each allows.
DECLARATIONS = {
    "sample_dimension": "2 or 3: random numbers per sample (u is n x 3, the lobe-selection number first)",
    "channels": "an integer >= 1: values per f and weight (f and weight are n x C)",
    "delta": "true: a sample response ends with n delta flags (float64, 1.0 for delta)",
    "delta_probability": "true: the child answers op 4 (wi -> the probability of a delta sample)",
    "delta_only": "true: every sample is delta",
    "transmits": "true: the BSDF transmits (wo below the surface)",
    "two_sided": "true: wi below the horizon is valid",
    "adjoint": "true: eval is the adjoint BSDF (importance transport)",
    "ior": "[ext_ior, int_ior]: finite numbers > 0 (the +z and -z sides)",
}
MAX_CHANNELS = 1024


def parse_declarations(text: str, program: str) -> dict[str, Any]:
    """The declarations of a ready message ``name`` or ``name\\0{json}`` (validated).

    Raises
    ------
    AdapterError
        The JSON is not an object, or a key or value is not one :data:`DECLARATIONS` allows.
    """
    _name, sep, body = text.partition("\0")
    if not sep or not body.strip():
        return {}
    try:
        decl = json.loads(body)
    except ValueError as exc:
        raise AdapterError(f"adapter program {program}: the declarations after the name in its handshake are not "
                           f"JSON ({exc}): {body[:200]!r}") from None
    if not isinstance(decl, dict):
        raise AdapterError(f"adapter program {program}: the declarations in its handshake must be a JSON object, "
                           f"got {body[:200]!r}")
    allowed = "; ".join(f"{k}: {v}" for k, v in DECLARATIONS.items())
    out: dict[str, Any] = {}
    for key, value in decl.items():
        ok = True
        if key == "sample_dimension":
            ok = type(value) is int and value in (2, 3)
        elif key == "channels":
            ok = type(value) is int and 1 <= value <= MAX_CHANNELS
        elif key == "ior":
            ok = (isinstance(value, list) and len(value) == 2
                  and all(type(v) in (int, float) and math.isfinite(v) and v > 0 for v in value))
            value = (float(value[0]), float(value[1])) if ok else value
        elif key in DECLARATIONS:
            ok = isinstance(value, bool)
        else:
            raise AdapterError(f"adapter program {program}: unknown declaration {key!r} in its handshake; "
                               f"allowed: {allowed}")
        if not ok:
            raise AdapterError(f"adapter program {program}: declaration {key}={value!r} is invalid; "
                               f"allowed: {DECLARATIONS[key]}")
        out[key] = value
    return out


def _timeout(material: dict[str, Any], timeout_s: float | None) -> float:
    raw: Any = timeout_s
    name = "exec_timeout"
    if raw is None:
        raw = material.get("exec_timeout")
    if raw is None and os.environ.get("BSDFCHECK_EXEC_TIMEOUT"):
        raw, name = os.environ["BSDFCHECK_EXEC_TIMEOUT"], "BSDFCHECK_EXEC_TIMEOUT"
    if raw is None:
        return DEFAULT_TIMEOUT_S
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise BadInputError(name, raw, "a number of seconds in (0, 86400]") from None
    if not (0.0 < value <= 86400.0):
        raise BadInputError(name, raw, "a number of seconds in (0, 86400]")
    return value


#: Process groups of the live children of this process (pgid -> Popen); see :func:`kill_all_groups`.
_GROUPS: dict[int, subprocess.Popen] = {}


def _exited_unreaped(proc: subprocess.Popen, timeout: float) -> bool:
    """Wait up to ``timeout`` s for ``proc`` to exit *without reaping it* (its pid, which is also
    its process group's id, stays reserved, so killing the group afterwards cannot hit a stranger)."""
    deadline = time.monotonic() + timeout
    while True:
        if proc.returncode is not None:
            return True
        try:
            info = os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:
            return True
        except (AttributeError, OSError):  # no waitid: fall back to reaping
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                return True
            except subprocess.TimeoutExpired:
                return False
        if info is not None:
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the child's whole process group (it and whatever it started), then reap the child."""
    pgid = proc.pid  # start_new_session: the child leads its own group
    # Even after the child was reaped, its id stays reserved while its group has members (Linux
    # does not reuse a pid that names a live process group), so this reaches only what it started.
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    except AttributeError:  # no process groups (Windows)
        if proc.returncode is None:
            proc.kill()
    try:
        proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        pass
    _GROUPS.pop(pgid, None)


def kill_all_groups() -> None:
    """SIGKILL the process groups of every ``exec:`` child still running (a worker that is being
    stopped calls this from its SIGTERM handler; normal exits go through each adapter's finalizer)."""
    for proc in list(_GROUPS.values()):
        _kill_group(proc)


def _close(proc: subprocess.Popen, stderr) -> None:
    """Finalizer (also at interpreter exit): ask the child to close, then kill its process group."""
    try:
        if proc.poll() is None:
            assert proc.stdin is not None  # started with stdin=PIPE
            try:
                os.set_blocking(proc.stdin.fileno(), True)
                proc.stdin.write(HEADER.pack(OPS["close"], 0, 0))
                proc.stdin.close()
            except (OSError, ValueError):
                pass
            _exited_unreaped(proc, 2.0)
        _kill_group(proc)  # also the grandchildren a child left behind when it exited
        for f in (proc.stdin, proc.stdout):
            try:
                if f is not None:
                    f.close()
            except OSError:
                pass
    finally:
        stderr.close()


class ProcessAdapter:
    """Runs a child program and speaks the process protocol with it.

    Parameters
    ----------
    command : str
        The program (and optional arguments) after ``exec:``.
    material : dict
        Sent to the child as JSON in the handshake (less :data:`LOCAL_KEYS`).
    timeout_s : float, optional
        Seconds one request may take; overrides the material key and the environment.

    Attributes
    ----------
    sample_dimension : int
        2, or what the child declares (2 or 3).
    channels : int
        1, or what the child declares.
    delta_only, transmits, two_sided, adjoint : bool
        Set only when the child declares them.
    ior : tuple of float
        ``(ext_ior, int_ior)``, set only when the child declares it.
    delta_probability : callable
        ``delta_probability(wi) -> (N,)`` (op 4), set only when the child declares it.
    """

    #: ``sample``, ``pdf`` and ``eval`` return new arrays on each call (copied from what the pipe delivered), so
    #: the batch checks reduce a batch while the child works on the next.
    fresh_outputs = True

    delta_only: bool
    transmits: bool
    two_sided: bool
    adjoint: bool
    ior: tuple[float, float]
    delta_probability: Callable[[np.ndarray], np.ndarray]

    def __init__(self, command: str, material: dict[str, Any], timeout_s: float | None = None):
        argv = shlex.split(command or "")
        if not argv:
            raise BadInputError("adapter", f"exec:{command}", "exec:path/to/program [args...]")
        prog = Path(argv[0]).expanduser()
        if os.sep in argv[0] or prog.exists():
            if not prog.is_file():
                raise BadInputError("adapter", f"exec:{command}", f"an existing program (no file at {prog.resolve()})")
            if not os.access(prog, os.X_OK):
                raise BadInputError("adapter", f"exec:{command}", f"an executable program ({prog} is not executable)")
            # absolute, symlinks kept: a venv's bin/python is a symlink whose target runs without the venv
            argv[0] = str(prog.absolute())
        self.argv = argv
        self.timeout_s = _timeout(material, timeout_s)
        self.material = {k: v for k, v in material.items() if k not in LOCAL_KEYS}
        self._stderr = tempfile.TemporaryFile()
        try:
            # Its own session and process group: a timeout, an error or our exit kills the group, so
            # no grandchild it started outlives bsdfcheck (and Ctrl-C reaches it through us only).
            self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
                                         bufsize=0, start_new_session=True)
        except OSError as exc:
            self._stderr.close()
            raise AdapterError(f"could not start adapter program {argv[0]}: {exc}") from None
        _GROUPS[self.proc.pid] = self.proc
        self._finalizer = weakref.finalize(self, _close, self.proc, self._stderr)
        assert self.proc.stdin is not None and self.proc.stdout is not None  # both are pipes
        os.set_blocking(self.proc.stdin.fileno(), False)
        self._dead: str | None = None
        self.sample_dimension = 2
        self.channels = 1
        self._delta = False
        self.name = self._handshake()

    # --- plumbing ---------------------------------------------------------------------
    def stderr_tail(self, limit: int = STDERR_TAIL) -> str:
        """The last ``limit`` characters the child wrote to stderr."""
        try:
            self._stderr.flush()
            size = self._stderr.seek(0, os.SEEK_END)
            self._stderr.seek(max(0, size - limit))
            return self._stderr.read().decode("utf-8", "replace")
        except (OSError, ValueError):
            return ""

    def _fail(self, what: str) -> AdapterError:
        """Mark the child unusable, stop it, and build the error (with its stderr tail)."""
        _kill_group(self.proc)
        rc = self.proc.returncode
        tail = self.stderr_tail().strip()
        msg = f"adapter program {self.argv[0]}: {what}"
        if rc is not None and rc != 0 and "exited" not in what and "killed" not in what:
            msg += f" (exit status {rc})"
        msg += f"; stderr tail:\n{tail}" if tail else "; it wrote nothing to stderr"
        self._dead = msg
        return AdapterError(msg)

    def _exchange(self, payload: bytes, header_size: int, body_size, what: str) -> tuple[bytes, bytes]:
        """Write ``payload``; read a header of ``header_size`` bytes and the body it announces.

        ``body_size(header_bytes) -> int`` returns the body length once the header is in.
        """
        if self._dead:
            raise AdapterError(f"{self._dead}\n(the program is no longer running)")
        deadline = time.monotonic() + self.timeout_s
        assert self.proc.stdin is not None and self.proc.stdout is not None  # both are pipes
        out_fd, in_fd = self.proc.stdin.fileno(), self.proc.stdout.fileno()
        view = memoryview(payload)
        sent = 0
        buf = bytearray()
        need: int | None = None
        with selectors.DefaultSelector() as sel:
            if len(view):
                sel.register(out_fd, selectors.EVENT_WRITE)
            sel.register(in_fd, selectors.EVENT_READ)
            while need is None or len(buf) < need:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    raise self._fail(f"no answer to {what} within {self.timeout_s:g} s (hung?); it was killed")
                for key, _ in sel.select(min(remaining, WAKE_S)):
                    if key.fd == out_fd:
                        try:
                            sent += os.write(out_fd, view[sent : sent + (1 << 20)])
                        except BlockingIOError:
                            continue
                        except (BrokenPipeError, ConnectionResetError):
                            sel.unregister(out_fd)  # the child stopped reading; see what it says
                            continue
                        if sent >= len(view):
                            sel.unregister(out_fd)
                    else:
                        want = (need - len(buf)) if need is not None else header_size - len(buf)
                        chunk = os.read(in_fd, max(1, min(want, 1 << 22)))
                        if not chunk:
                            rc = self.proc.wait(timeout=5.0) if self.proc.poll() is None else self.proc.returncode
                            raise self._fail(f"exited with status {rc} during {what}"
                                             f" (got {len(buf)} of {need or header_size} bytes)")
                        buf += chunk
                        if need is None and len(buf) >= header_size:
                            need = header_size + body_size(bytes(buf[:header_size]))
        return bytes(buf[:header_size]), bytes(buf[header_size:need])

    def _handshake(self) -> str:
        try:
            body = json.dumps(self.material, sort_keys=True, allow_nan=False).encode()
        except (TypeError, ValueError) as exc:
            raise BadInputError("material", self.material, f"finite numbers and strings only ({exc})") from None
        payload = HANDSHAKE_OUT.pack(MAGIC, PROTOCOL_VERSION, len(body)) + body

        def body_size(h: bytes) -> int:
            magic, _version, _status, length = HANDSHAKE_IN.unpack(h)
            if magic != MAGIC:
                raise self._fail(f"handshake answered with magic {magic!r}, expected {MAGIC!r}")
            if length > MAX_MESSAGE:
                raise self._fail(f"handshake message length {length} exceeds {MAX_MESSAGE}")
            return length

        head, msg = self._exchange(payload, HANDSHAKE_IN.size, body_size, "the handshake")
        _magic, version, status, _length = HANDSHAKE_IN.unpack(head)
        text = msg.decode("utf-8", "replace")
        if version != PROTOCOL_VERSION:
            raise self._fail(f"speaks protocol version {version}; bsdfcheck speaks {PROTOCOL_VERSION}")
        if status == 1:
            self._fail("rejected the material")
            raise BadInputError("material", self.material, f"a material {self.argv[0]} accepts ({text})")
        if status != 0:
            raise self._fail(f"failed to initialize (status {status}): {text}")
        try:
            decl = parse_declarations(text, self.argv[0])
        except AdapterError:
            _kill_group(self.proc)
            raise
        self.sample_dimension = decl.pop("sample_dimension", 2)
        self.channels = decl.pop("channels", 1)
        self._delta = decl.pop("delta", False)
        if decl.pop("delta_probability", False):
            self.delta_probability = self._delta_probability
        for key, value in decl.items():  # delta_only, transmits, two_sided, adjoint, ior
            setattr(self, key, value)
        return text.partition("\0")[0]

    def _request(self, op: str, n: int, arrays: list[np.ndarray], out_per_row: int) -> np.ndarray:
        code = OPS[op]
        payload = b"".join([HEADER.pack(code, 0, n)] + [np.ascontiguousarray(a, dtype=F64).tobytes() for a in arrays])
        what = f"{op}(n={n})"

        def body_size(h: bytes) -> int:
            status, echo, count = HEADER.unpack(h)
            if status != 0:
                if count > MAX_MESSAGE:
                    raise self._fail(f"error message length {count} for {what} exceeds {MAX_MESSAGE}")
                return count
            if echo != code:
                raise self._fail(f"answered {what} with op {echo}, expected {code}")
            if count != n:
                raise self._fail(f"answered {what} with {count} rows, expected {n} (wrong sizes)")
            return n * out_per_row * 8

        head, body = self._exchange(payload, HEADER.size, body_size, what)
        status, _echo, _count = HEADER.unpack(head)
        if status != 0:
            raise AdapterError(f"adapter program {self.argv[0]} reported an error in {what}: "
                               f"{body.decode('utf-8', 'replace')}")
        return np.frombuffer(body, dtype=F64).astype(np.float64)

    # --- the protocol -----------------------------------------------------------------
    def _shaped(self, values: np.ndarray, n: int) -> np.ndarray:
        return values if self.channels == 1 else values.reshape(n, self.channels)

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """Op 1: ``(wi, u) -> (wo, pdf, weight)``, or ``(wo, pdf, weight, delta)`` for a child that
        declares ``delta`` (``delta`` a bool array)."""
        n = len(wi)
        c = self.channels
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (n, self.sample_dimension):
            raise AdapterError(f"u has shape {u.shape}, expected {(n, self.sample_dimension)}")
        out = self._request("sample", n, [wi, u], 4 + c + (1 if self._delta else 0))
        wo, pdf = out[: 3 * n].reshape(n, 3), out[3 * n : 4 * n]
        weight = self._shaped(out[4 * n : (4 + c) * n], n)
        if self._delta:
            return wo, pdf, weight, out[(4 + c) * n :] != 0.0
        return wo, pdf, weight

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Op 2: ``(wi, wo) -> f``: ``(N,)``, or ``(N, C)`` for C declared channels."""
        return self._shaped(self._request("eval", len(wi), [wi, wo], self.channels), len(wi))

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Op 3: ``(wi, wo) -> pdf``."""
        return self._request("pdf", len(wi), [wi, wo], 1)

    def _delta_probability(self, wi: np.ndarray) -> np.ndarray:
        """Op 4: ``wi -> `` the probability of a delta sample (bound as :attr:`delta_probability`)."""
        return self._request("delta_probability", len(wi), [wi], 1)

    def close(self) -> None:
        """Send ``close`` and wait for the child (also done when the adapter is collected)."""
        self._finalizer()
