"""Run a list of raw FMI calls on one FMU in this process and report each call as a JSON line.

``python -m tests.fmi_call_driver`` reads ``{"fmus": [path, ...]}`` from the first line of
stdin (an FMU is a ``.fmu`` archive or its unpacked folder), then one call per line, and calls
the FMU's C functions through fmpy's ctypes table, with no status check in between, as a host
that does everything wrong would.  After every call it prints one line::

    {"call": i, "status": "ok" | "warning" | "discard" | "error" | "fatal" | "NULL" | null,
     "messages": [[status, text], ...], "values": {"<type>:<vr>": value, ...} | null, "out": ...}

``values`` are all the variables the modelDescription declares, read after the call (``null``
while there is no instance); ``out`` is what the call returned besides its status (a
lastSuccessfulTime, a value read).  A crash or a hang of the FMU ends this process: the caller
runs it as a subprocess with a timeout, and the lines printed so far say where it happened.

``"hide": [package, ...]`` in the first line makes the packages uninstalled for this process
(a host Python that lacks them).  A call is a list ``[name, *arguments]``, on instance 0 (the
first FMU) unless it ends in an ``{"i": n}`` dict:

- ``instantiate`` ``{name, token, location}``: each ``"default"`` (the FMU's own), ``null``
  (NULL) or a value; the location is a path for FMI 3.0, a URI for FMI 2.0 (or ``"uri:<path>"``,
  which is percent-encoded here as fmpy does);
- ``setup`` t0 (FMI 2.0), ``enter`` t0 (FMI 3.0: the start time; FMI 2.0: none), ``exit``,
  ``terminate``, ``reset``, ``free`` (the states of the instance keep dangling pointers that no
  later state can have), ``last_time`` (FMI 2.0 ``fmi2GetRealStatus``), ``gc``;
- ``get`` type [vr...]; ``set`` type [vr...] [value...]: a float may be ``"nan"``, ``"inf"``,
  ``"-inf"``; a string is ``{"hex": "ff00"}`` for bytes that need not be UTF-8;
- ``step`` t h: ``out`` is FMI 3.0's lastSuccessfulTime;
- ``get_state`` slot, ``set_state`` slot, ``free_state`` slot, ``serialize`` slot (into the
  blob of the same name), ``deserialize`` blob slot; ``blob`` name kind source [field, value]
  makes a blob from the blob ``source``: ``truncated`` (half of it), ``garbage`` (its bytes
  reversed), ``field`` (the JSON document with ``state.<field>`` set to ``value``, a dotted path:
  corrupt but well formed), ``empty``.
"""
from __future__ import annotations

import atexit
import ctypes
import gc
import json
import math
import os
import select
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from fmpy import extract, read_model_description

STATUS = ("ok", "warning", "discard", "error", "fatal")
_C2 = {"Real": ctypes.c_double, "Integer": ctypes.c_int32, "Boolean": ctypes.c_int32,
       "String": ctypes.c_char_p}
_C3 = {"Float64": ctypes.c_double, "Int32": ctypes.c_int32, "Boolean": ctypes.c_bool,
       "String": ctypes.c_char_p}


def number(value):
    """A JSON value as the C value it stands for (``"nan"``, ``"inf"``, ``{"hex": ...}``)."""
    if isinstance(value, dict):
        return bytes.fromhex(value["hex"])
    if isinstance(value, str) and value in ("nan", "inf", "-inf"):
        return float(value)
    if isinstance(value, str):
        return value.encode()
    return value


def jsonable(value):
    """A C value as JSON (floats that are not finite as strings, bytes as text)."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, bytes):
        return value.decode("utf-8", "backslashreplace")
    return value


class Instance:
    """One FMU's library and, once instantiated, its instance handle."""

    def __init__(self, path: str) -> None:
        folder = Path(path)
        self.dir = str(folder) if folder.is_dir() else extract(path)
        self.md = read_model_description(self.dir)
        self.v3 = self.md.fmiVersion.startswith("3")
        ident = self.md.coSimulation.modelIdentifier
        if self.v3:
            from fmpy.fmi3 import FMU3Slave, fmi3IntermediateUpdateCallback, fmi3LogMessageCallback

            self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self.dir, modelIdentifier=ident)
            self._callback = fmi3LogMessageCallback(
                lambda env, status, category, message: self._log(status, message))
            self._no_update = fmi3IntermediateUpdateCallback()  # NULL
        else:
            from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, \
                fmi2CallbackLoggerTYPE

            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir, modelIdentifier=ident)
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = fmi2CallbackLoggerTYPE(
                lambda env, name, status, category, message: self._log(status, message))
            self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
            self._callbacks.freeMemory = defaultCallbacks.freeMemory
        self.f = self.fmu._functions
        self.handle = None
        self.messages: list[list] = []
        self.states: dict[str, ctypes.c_void_p] = {}
        self.variables = [(v.type, v.valueReference) for v in self.md.modelVariables]

    def _log(self, status: int, message: bytes | None) -> None:
        text = message.decode("utf-8", "backslashreplace") if message else ""
        self.messages.append([STATUS[status] if 0 <= status < 5 else str(status), text])

    def fn(self, name: str):
        return self.f[f"fmi{3 if self.v3 else 2}{name}"]

    # ------------------------------------------------------------------ instantiation
    def instantiate(self, args: dict):
        name = self._arg(args, "name", b"fuzzed")
        token = self._arg(args, "token", self.md.guid.encode())
        resources = Path(self.dir) / "resources"
        default = (f"{resources}/" if self.v3 else resources.as_uri())
        location = args.get("location", "default")
        if isinstance(location, str) and location.startswith("uri:"):
            location = "file://" + quote(location[4:], safe="/")
        location = self._arg({"location": location}, "location", default.encode())
        if self.v3:
            handle = self.fn("InstantiateCoSimulation")(name, token, location, False, True, False,
                                                        False, None, 0, None, self._callback,
                                                        self._no_update)
        else:
            handle = self.fn("Instantiate")(name, 1, token, location, ctypes.byref(self._callbacks),
                                            False, True)
        if handle:  # a refused instantiation leaves the live instance, if any
            self.handle = self.fmu.component = handle
        return "ok" if handle else "NULL", None

    @staticmethod
    def _arg(args: dict, key: str, default: bytes):
        value = args.get(key, "default")
        if value == "default":
            return default
        return None if value is None else number(value)

    # ------------------------------------------------------------------ values
    def _array(self, type_: str, values):
        ctype = (_C3 if self.v3 else _C2)[type_]
        return (ctype * max(len(values), 1))(*values)

    def get(self, type_: str, vrs: list[int]):
        out = self._array(type_, [None if type_ == "String" else 0] * len(vrs))
        refs = (ctypes.c_uint32 * max(len(vrs), 1))(*vrs)
        extra = [len(vrs)] if self.v3 else []
        status = self.fn(f"Get{type_}")(self.handle, refs, len(vrs), out, *extra)
        return status, [jsonable(out[i]) for i in range(len(vrs))]

    def set(self, type_: str, vrs: list[int], values: list):
        values = [number(v) for v in values]
        refs = (ctypes.c_uint32 * max(len(vrs), 1))(*vrs)
        extra = [len(values)] if self.v3 else []
        return self.fn(f"Set{type_}")(self.handle, refs, len(vrs), self._array(type_, values),
                                      *extra), None

    def snapshot(self):
        """Every declared variable's value (``None`` where the read was refused)."""
        if self.handle is None:
            return None
        kept = len(self.messages)
        values = {}
        for type_, vr in self.variables:
            status, read = self.get(type_, [vr])
            values[f"{type_}:{vr}"] = read[0] if status < 3 else None
        del self.messages[kept:]  # reading is not the call
        return values

    # ------------------------------------------------------------------ the other calls
    def step(self, t, h):
        t, h = number(t), number(h)
        if self.v3:
            flags = [ctypes.c_bool() for _ in range(3)]
            last = ctypes.c_double(-12345.0)
            status = self.fn("DoStep")(self.handle, t, h, False, *map(ctypes.byref, flags),
                                       ctypes.byref(last))
            return status, jsonable(last.value)
        return self.fn("DoStep")(self.handle, t, h, False), None

    def call(self, name: str, args: list, blobs: dict):
        if name == "instantiate":
            return self.instantiate(args[0] if args else {})
        if name == "free":
            self.fn("FreeInstance")(self.handle)
            self.handle = self.fmu.component = None
            for k, state in enumerate(self.states.values()):  # the states died with it: the
                if state.value:  # host keeps dangling pointers that no later state can equal
                    state.value = 0x1000 + 16 * k
            return None, None
        if name == "gc":
            gc.collect()
            return None, None
        if name == "setup":
            return self.f["fmi2SetupExperiment"](self.handle, False, 0.0, number(args[0]), False,
                                                 0.0), None
        if name == "enter":
            if self.v3:
                return self.fn("EnterInitializationMode")(self.handle, False, 0.0, number(args[0]),
                                                          False, 0.0), None
            return self.fn("EnterInitializationMode")(self.handle), None
        if name in ("exit", "terminate", "reset"):
            return self.fn({"exit": "ExitInitializationMode", "terminate": "Terminate",
                            "reset": "Reset"}[name])(self.handle), None
        if name == "last_time":
            value = ctypes.c_double(-12345.0)
            status = self.f["fmi2GetRealStatus"](self.handle, 2, ctypes.byref(value))
            return status, jsonable(value.value)
        if name == "get":
            return self.get(*args)
        if name == "set":
            return self.set(*args)
        if name == "step":
            return self.step(*args)
        return self.state_call(name, args, blobs)

    def state_call(self, name: str, args: list, blobs: dict):
        spell = "FMUState" if self.v3 else "FMUstate"
        if name == "get_state":
            state = self.states.setdefault(args[0], ctypes.c_void_p())
            return self.fn(f"Get{spell}")(self.handle, ctypes.byref(state)), bool(state.value)
        state = self.states.setdefault(args[-1], ctypes.c_void_p())
        before = state.value
        if name == "set_state":
            return self.fn(f"Set{spell}")(self.handle, state), None
        if name == "free_state":
            return self.fn(f"Free{spell}")(self.handle, ctypes.byref(state)), None
        if name == "serialize":
            size = ctypes.c_size_t()
            status = self.fn(f"Serialized{spell}Size")(self.handle, state, ctypes.byref(size))
            if status > 1:
                return status, None
            data = (ctypes.c_uint8 * max(size.value, 1))()
            status = self.fn(f"Serialize{spell}")(self.handle, state, ctypes.cast(
                data, ctypes.POINTER(self.fn(f"Serialize{spell}").argtypes[2]._type_)), size.value)
            blobs[args[0]] = bytes(data[:size.value])
            return status, size.value
        if name == "deserialize":
            data = blobs.get(args[0], b"")
            buffer = (ctypes.c_uint8 * max(len(data), 1)).from_buffer_copy(data or b"\0")
            func = self.fn(f"DeSerialize{spell}" if not self.v3 else "DeserializeFMUState")
            status = func(self.handle, ctypes.cast(buffer, ctypes.POINTER(func.argtypes[1]._type_)),
                          len(data), ctypes.byref(state))
            return status, {"kept": state.value == before} if status > 1 else None
        raise ValueError(f"unknown call {name!r}")


@dataclass
class Run:
    """What the driver reported: one record per call made, and how the process ended."""

    records: list[dict]
    ending: str  # "done", "crash (signal 11)", "exit 1", "hang (> 60 s)"
    stderr: str

    @property
    def results(self) -> list[tuple[str | None, list[str]]]:
        """``(status, message texts)`` of each call."""
        return [(r["status"], [m[1] for m in r["messages"]]) for r in self.records]


def _command() -> tuple[list[str], dict, str]:
    root = str(Path(__file__).resolve().parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    return [sys.executable, "-m", "tests.fmi_call_driver"], env, root


_UNPACKED: dict[str, str] = {}


def unpacked(fmu) -> str:
    """An FMU archive's folder, unpacked once per process (removed at exit); a folder as it is."""
    path = str(fmu)
    if Path(path).is_dir():
        return path
    if path not in _UNPACKED:
        folder = tempfile.mkdtemp(prefix="sdmrac-fuzzed-")
        atexit.register(shutil.rmtree, folder, True)
        _UNPACKED[path] = str(extract(path, unzipdir=folder))
    return _UNPACKED[path]


def _header(fmus, hide) -> str:
    return json.dumps({"fmus": [unpacked(f) for f in fmus], "hide": list(hide)}) + "\n"


def run_calls(fmus, calls: list, hide=(), timeout: float = 120.0) -> Run:
    """Run ``calls`` on ``fmus`` (paths) in a driver process; a crash or hang is its ending."""
    command, env, root = _command()
    request = _header(fmus, hide) + "".join(json.dumps(call) + "\n" for call in calls)
    try:
        done = subprocess.run(command, input=request, capture_output=True, text=True,
                              timeout=timeout, env=env, cwd=root)
        stdout, stderr, code = done.stdout, done.stderr, done.returncode
    except subprocess.TimeoutExpired as exc:
        stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        stderr = exc.stderr.decode() if isinstance(exc.stderr, bytes) else (exc.stderr or "")
        code = None
    lines = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    records = [line for line in lines if "call" in line]
    return Run(records, "done" if any(line.get("done") for line in lines) else _ending(code, timeout),
               stderr[-2000:])


def _ending(code: int | None, timeout: float) -> str:
    if code is None:
        return f"hang (> {timeout:g} s)"
    return f"crash (signal {-code})" if code < 0 else f"exit {code}"


class Session:
    """A driver process that takes one call at a time (a state machine decides the next)."""

    def __init__(self, fmus, hide=(), timeout: float = 60.0) -> None:
        command, env, root = _command()
        self.timeout = timeout
        self.stderr = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.stderr, text=True, env=env, cwd=root)
        self.proc.stdin.write(_header(fmus, hide))
        self.proc.stdin.flush()

    def call(self, call: list) -> dict | str:
        """The call's record, or how the process ended instead ("crash (signal 11)", "hang ...")."""
        try:
            self.proc.stdin.write(json.dumps(call) + "\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            pass
        ready, _, _ = select.select([self.proc.stdout], [], [], self.timeout)
        line = self.proc.stdout.readline() if ready else None
        if line:
            return json.loads(line)
        if line is None:
            self.proc.kill()
        self.proc.wait()
        return _ending(None if line is None else self.proc.returncode, self.timeout)

    def error_output(self) -> str:
        self.stderr.seek(0)
        return self.stderr.read()[-2000:]

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=self.timeout)
            except (BrokenPipeError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        self.stderr.close()


def make_blob(blobs: dict, name: str, kind: str, source: str, *edit) -> None:
    data = blobs.get(source, b"")
    if kind == "truncated":
        blobs[name] = data[:len(data) // 2]
    elif kind == "garbage":
        blobs[name] = data[::-1] or b"\xff\x00garbage"
    elif kind == "empty":
        blobs[name] = b""
    elif kind == "field":
        try:
            doc = top = json.loads(data.decode())
            *path, last = ["state", *edit[0].split(".")]
            for key in path:
                doc = doc[key]
            doc[last] = edit[1]
        except (ValueError, TypeError, KeyError):  # not a state document: nothing to edit
            blobs[name] = data
            return
        blobs[name] = json.dumps(top).encode()
    else:
        raise ValueError(f"unknown blob kind {kind!r}")


class _Hidden:
    """A meta-path finder for which the named top-level packages are not installed."""

    def __init__(self, names) -> None:
        self.names = set(names)

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in self.names:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


def main() -> int:
    request = json.loads(sys.stdin.readline())
    if request.get("hide"):  # a host Python without these packages
        sys.meta_path.insert(0, _Hidden(request["hide"]))
    instances = [Instance(path) for path in request["fmus"]]
    blobs: dict[str, bytes] = {}
    out = sys.stdout
    i = 0
    while line := sys.stdin.readline():
        call = json.loads(line)
        on = call[-1] if len(call) > 1 and isinstance(call[-1], dict) and "i" in call[-1] else None
        args, target = (call[1:-1], on["i"]) if on else (call[1:], 0)
        fmu = instances[target]
        kept = len(fmu.messages)
        if call[0] == "blob":
            make_blob(blobs, *args)
            status, extra = None, None
        else:
            status, extra = fmu.call(call[0], args, blobs)
        record = {"call": i, "status": STATUS[status] if isinstance(status, int) else status,
                  "messages": fmu.messages[kept:], "values": fmu.snapshot() if target == 0 else None,
                  "out": extra}
        out.write(json.dumps(record) + "\n")
        out.flush()
        i += 1
    out.write(json.dumps({"done": True}) + "\n")
    out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
