"""Checkpoints for ``resume=true``, what a run directory holds (:func:`inspect_run`) and whether
a run may continue in it (:func:`check_resume`).

A checkpoint is taken after an iteration (at most every ``checkpoint_interval_s`` seconds) and
holds everything the next iteration depends on: the learner's state (parameters, WGPPI's
memory, the hierarchical buffers and option state, its numpy and torch generators), the
recorder's counters and learning curve (each iteration's mean return and env steps, which the
run's ``objective`` is computed from), the random state of each of the run's sub-envs (every
iteration starts each episode with a reset, so nothing else of an env carries over) and how
many log messages the iterations up to it wrote. Resuming copies those messages into a fresh
log (:meth:`hrl_trpo.logs.mcaplog.RunLog.resume`) and plays on from the next iteration, so
what the run writes (its records, summary and ``objective.json``) is what a run never
interrupted writes, timings aside.

A checkpoint holds data, never code, so that one from a directory someone else shared cannot
run anything when it is loaded. ``checkpoint.ckpt`` is a header line (:data:`MAGIC`), the
iteration, the message count and a CRC-32 of those and the rest, then a zip archive laid out as
numpy's ``.npz``, stored uncompressed: ``state.json`` and one ``a<n>.npy`` per array, read with
``allow_pickle=False``. ``state.json`` describes each value as a tagged JSON node
(:class:`_Encoder`): numbers, strings, lists, tuples, dicts, deques; numpy arrays and scalars
and torch tensors (exact dtype, strides, ``requires_grad``) by the array that holds them;
numpy generators as their bit generator's state and seed sequence, torch generators as their
state bytes; a torch module as its ``state_dict``; an object of this package's classes as its
attributes; a value shared by several attributes once, then by reference. Code (functions,
classes, the config) is not written: on resume the learner is built as a fresh run builds it,
and :meth:`SavedState.restore` puts the saved values into it, checking that each piece of code
the checkpoint expects is where the fresh learner has it. A class is only ever named to be
checked, or to make an object of one of this package's own classes (without calling it), never
imported or looked up anywhere else.

It is written atomically (:func:`hrl_trpo.logs.files.write_atomic`: a temporary file of its
own, ``fsync``, ``rename``, ``fsync`` of the directory; never through a symlink), after the log
it refers to is on disk: a kill at any moment leaves the previous checkpoint or the new one,
never a mixture. A checkpoint of the pickle format (``checkpoint.pkl``) is refused unread.
"""

from __future__ import annotations

import abc
import collections
import inspect
import io
import json
import re
import struct
import sys
import types
import warnings
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf

from hrl_trpo.config import RECORD_FREE, flatten_config, with_schema_defaults
from hrl_trpo.lazy import torch_loaded
from hrl_trpo.logs import DONE_FILE, ERROR_FILE, METRICS_FILE
from hrl_trpo.logs.files import UnsafePathError, write_atomic
from hrl_trpo.shared import FAULT, UserError

CHECKPOINT_FILE = "checkpoint.ckpt"
PICKLE_FILE = "checkpoint.pkl"
"""Where the pickle format kept its checkpoints: one found there is refused, never read."""
MAGIC = b"hrl_trpo checkpoint 2\n"
PICKLE_MAGIC = b"hrl_trpo checkpoint 1\n"
_COUNTS = struct.Struct("<qq")
_HEAD = struct.Struct("<qqI")
"""After the magic bytes: the iteration, the log's message count, and the CRC-32 of those two
and the payload."""
STATE_MEMBER = "state.json"
_ARRAY_MEMBER = re.compile(r"(a\d+)\.npy")
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # the same bytes for the same state


class CheckpointError(Exception):
    """A checkpoint that cannot be read back (damaged, from another format, or describing
    something other than what this code builds)."""


class PickleCheckpointError(CheckpointError):
    """A checkpoint of the pickle format: never loaded, since loading a pickle runs whatever
    code it names."""


def pickle_refusal(path: Path) -> PickleCheckpointError:
    """Why the pickle checkpoint at ``path`` is not loaded, and what to do."""
    return PickleCheckpointError(
        f"{path}: a checkpoint of an earlier hrl_trpo, a pickle, which can run code as it "
        "loads: it is not loaded. Delete it to start the run over (resume=true then sets its "
        "log aside), or resume the run with the version that wrote it"
    )


@dataclass
class Checkpoint:
    """A run after iteration ``iteration``, whose log then held ``messages`` messages.

    ``learner``: to :func:`save`, the learner itself; from :func:`load`, its
    :class:`SavedState`, to :meth:`~SavedState.restore` into a learner built as the run builds
    one."""

    iteration: int
    messages: int
    learner: Any
    recorder: dict[str, Any]
    env_rngs: list[dict[str, Any]]


def save(directory: Path, checkpoint: Checkpoint) -> None:
    """Write ``directory/checkpoint.ckpt`` atomically. Raises :class:`CheckpointError` for a
    state holding something that is not data (:class:`_Encoder`), or a checkpoint name that is
    a symbolic link."""
    encoder = _Encoder()
    state = {
        "format": "hrl_trpo checkpoint",
        "version": 2,
        "learner": encoder.encode(checkpoint.learner, "learner"),
        "recorder": _Encoder(encoder.arrays).encode(checkpoint.recorder, "recorder"),
        "env_rngs": _Encoder(encoder.arrays).encode(checkpoint.env_rngs, "env_rngs"),
    }
    payload = _archive(json.dumps(state).encode(), encoder.arrays)
    counts = _COUNTS.pack(checkpoint.iteration, checkpoint.messages)
    head = _HEAD.pack(checkpoint.iteration, checkpoint.messages, zlib.crc32(counts + payload))
    try:
        write_atomic(directory / CHECKPOINT_FILE, MAGIC + head + payload)
    except UnsafePathError as e:
        raise CheckpointError(str(e)) from None


def peek(directory: Path) -> tuple[int, bytes] | None:
    """The iteration the checkpoint in ``directory`` holds and its verified payload, without
    decoding it; ``None`` if there is none. Raises :class:`CheckpointError` for a damaged one,
    or one of the pickle format."""
    found = _verified(directory)
    return None if found is None else (found[0], found[2])


def _verified(directory: Path) -> tuple[int, int, bytes] | None:
    """The checkpoint's iteration, message count and payload, its CRC checked."""
    path = directory / CHECKPOINT_FILE
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        if (directory / PICKLE_FILE).exists() or (directory / PICKLE_FILE).is_symlink():
            raise pickle_refusal(directory / PICKLE_FILE) from None
        return None
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e.strerror})") from None
    if data.startswith(PICKLE_MAGIC):
        raise pickle_refusal(path)
    n = len(MAGIC) + _HEAD.size
    if not data.startswith(MAGIC) or len(data) < n:
        raise CheckpointError(f"{path}: not a checkpoint of this version (bad magic bytes)")
    iteration, messages, crc = _HEAD.unpack(data[len(MAGIC) : n])
    if zlib.crc32(_COUNTS.pack(iteration, messages) + data[n:]) != crc:
        raise CheckpointError(f"{path}: damaged (its CRC does not match)")
    return iteration, messages, data[n:]


def load(directory: Path) -> Checkpoint | None:
    """The checkpoint in ``directory``, ``None`` if it has none; its learner as a
    :class:`SavedState`. Raises :class:`CheckpointError` for one that fails its CRC, is of the
    pickle format, or holds anything but the arrays and JSON of :func:`save`."""
    path = directory / CHECKPOINT_FILE
    found = _verified(directory)
    if found is None:
        return None
    iteration, messages, payload = found
    state, arrays = _unarchive(path, payload)
    if not isinstance(state, dict) or state.get("version") != 2:
        raise CheckpointError(f"{path}: {STATE_MEMBER} is not the state of a checkpoint")
    try:
        recorder = _Decoder(arrays).decode(state["recorder"], _MISSING, "recorder")
        env_rngs = _Decoder(arrays).decode(state["env_rngs"], _MISSING, "env_rngs")
        learner = SavedState(state["learner"], arrays, path)
    except KeyError as e:
        raise CheckpointError(f"{path}: {STATE_MEMBER} has no {e}") from None
    except CheckpointError as e:
        raise CheckpointError(f"{path}: {e}") from None
    if not isinstance(recorder, dict) or not isinstance(env_rngs, list):
        raise CheckpointError(f"{path}: its recorder or env states are not what a run saves")
    return Checkpoint(iteration, messages, learner, recorder, env_rngs)


@dataclass(frozen=True)
class SavedState:
    """A learner as a checkpoint holds it: its ``state.json`` node and the arrays it names."""

    tree: Any
    arrays: Mapping[str, np.ndarray]
    path: Path

    def restore(self, learner: Any) -> Any:
        """``learner`` (built as a fresh run of the same config builds it) with the saved state
        put into it: the learner the run had when it was checkpointed. Raises
        :class:`CheckpointError` (naming the file and the attribute) where the checkpoint does
        not fit it."""
        try:
            return _Decoder(self.arrays).decode(self.tree, learner, "learner")
        except CheckpointError as e:
            raise CheckpointError(f"{self.path}: {e}") from None


# --- the format: a JSON tree of tagged nodes and the arrays it names ---------------------------


class _Missing:
    """Where the learner built for a resume has nothing to match a saved value."""

    def __repr__(self) -> str:
        return "nothing"


_MISSING: Any = _Missing()

_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
"""numpy's bit generators, by the name their state carries (the only names a checkpoint's
generator may give)."""


def _class_name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _code_name(value: Any) -> str | None:
    """What a piece of code in a learner is (checked, never looked up, on resume); ``None`` if
    ``value`` is not code this format leaves out."""
    if isinstance(value, type):
        return f"class {_class_name(value)}"
    if isinstance(value, types.FunctionType | types.BuiltinFunctionType):
        return f"function {value.__module__}:{value.__qualname__}"
    if isinstance(value, types.MethodType):
        return f"method {_class_name(type(value.__self__))}.{value.__name__}"
    if isinstance(value, types.ModuleType):
        return f"module {value.__name__}"
    if isinstance(value, DictConfig | ListConfig):
        return "config"  # checked against the run's own by check_resume
    return None


def _torch() -> Any:
    """torch if it is imported (no value can be a tensor otherwise): ``python -m
    hrl_trpo.sweeps.status`` reads checkpoints without importing it, and a closed-form run
    writes them without (:mod:`hrl_trpo.lazy`)."""
    return sys.modules["torch"] if torch_loaded() else None


class _Encoder:
    """A value as JSON nodes, its arrays put in ``arrays`` (``a<n>`` -> array).

    ``None``, bools, ints, floats and strings are themselves; everything else is a dict with a
    tag ``t``: ``list``, ``tuple``, ``deque`` (``items``, ``maxlen``), ``dict`` (``items``:
    key and value pairs), ``array`` and ``scalar`` (numpy; ``key`` of the array), ``tensor``
    (``key``, ``stride``, ``requires_grad``, ``parameter``), ``generator`` (numpy:
    ``bit_generator``, ``state``, ``seed_seq``), ``torch_generator`` (``key``: its state bytes),
    ``module`` (a torch module: ``class``, ``state``: its state_dict, ``training``), ``object``
    (``class``, ``attrs``), ``code`` (``what``: not written, the fresh learner's own) and
    ``ref`` (``id``: the value of an earlier node with that ``id``). Raises
    :class:`CheckpointError` naming the first value that is none of these."""

    def __init__(self, arrays: dict[str, np.ndarray] | None = None) -> None:
        self.arrays: dict[str, np.ndarray] = {} if arrays is None else arrays
        self.ids: dict[int, int] = {}
        self.alive: list[Any] = []  # what ids name stays alive: no id is reused meanwhile

    def encode(self, value: Any, path: str) -> Any:
        kind = type(value)
        if value is None or kind in (bool, int, float, str):
            return value
        if isinstance(value, np.generic):
            return {"t": "scalar", "key": self._array(np.asarray(value), path)}
        if id(value) in self.ids:
            return {"t": "ref", "id": self.ids[id(value)]}
        node_id = self.ids[id(value)] = len(self.ids)
        self.alive.append(value)
        node = self._node(value, path)
        return {"t": node.pop("t"), "id": node_id, **node}

    def _node(self, value: Any, path: str) -> dict[str, Any]:
        kind, torch = type(value), _torch()
        if kind in (list, tuple):
            items = [self.encode(v, f"{path}[{i}]") for i, v in enumerate(value)]
            return {"t": kind.__name__, "items": items}
        if kind is collections.deque:
            items = [self.encode(v, f"{path}[{i}]") for i, v in enumerate(value)]
            return {"t": "deque", "items": items, "maxlen": value.maxlen}
        if kind is dict:
            pairs = [[self.encode(k, f"{path} key"), self.encode(v, f"{path}[{k!r}]")]
                     for k, v in value.items()]  # fmt: skip
            return {"t": "dict", "items": pairs}
        if kind is np.ndarray:
            return {"t": "array", "key": self._array(value, path)}
        if kind is np.random.Generator:
            return self._generator(value, path)
        if torch is not None and kind in (torch.Tensor, torch.nn.Parameter):
            return self._tensor(value, path)
        if torch is not None and kind is torch.Generator:
            state = value.get_state().numpy()
            return {"t": "torch_generator", "key": self._array(state, path)}
        if torch is not None and isinstance(value, torch.nn.Module):
            state = dict(value.state_dict())
            training = [m.training for m in value.modules()]
            return {
                "t": "module",
                "class": _class_name(kind),
                "state": self.encode(state, f"{path}.state_dict()"),
                "training": training,
            }
        code = _code_name(value)
        if code is not None:
            return {"t": "code", "what": code}
        if _is_object(value):
            attrs = {k: self.encode(v, f"{path}.{k}") for k, v in _attributes(value).items()}
            return {"t": "object", "class": _class_name(kind), "attrs": attrs}
        raise CheckpointError(
            f"cannot checkpoint {path}: a {kind.__module__}.{kind.__qualname__} is none of the "
            "kinds of data a checkpoint holds"
        )

    def _array(self, array: np.ndarray, path: str) -> str:
        if array.dtype.hasobject:
            raise CheckpointError(f"cannot checkpoint {path}: an array of Python objects")
        key = f"a{len(self.arrays)}"
        self.arrays[key] = array
        return key

    def _tensor(self, tensor: Any, path: str) -> dict[str, Any]:
        if tensor.device.type != "cpu":
            raise CheckpointError(f"cannot checkpoint {path}: a tensor on {tensor.device}")
        try:
            array = tensor.detach().resolve_conj().resolve_neg().numpy()
        except (TypeError, RuntimeError) as e:  # a dtype numpy has not (bfloat16)
            raise CheckpointError(f"cannot checkpoint {path}: {e}") from None
        return {"t": "tensor", "key": self._array(array, path), "stride": list(tensor.stride()),
                "requires_grad": tensor.requires_grad,
                "parameter": type(tensor) is not _torch().Tensor}  # fmt: skip

    def _generator(self, generator: np.random.Generator, path: str) -> dict[str, Any]:
        bits = generator.bit_generator
        seq = bits.seed_seq
        seed_seq = None
        if isinstance(seq, np.random.SeedSequence):
            entropy = seq.entropy
            seed_seq = {
                "entropy": entropy if isinstance(entropy, int) else [int(e) for e in entropy],
                "spawn_key": [int(k) for k in seq.spawn_key],
                "pool_size": int(seq.pool_size),
                "n_children_spawned": int(seq.n_children_spawned),
            }
        state = bits.state
        return {"t": "generator", "bit_generator": type(bits).__name__,
                "state": _Encoder(self.arrays).encode(state, f"{path}.state"),
                "seed_seq": seed_seq}  # fmt: skip


def _is_object(value: Any) -> bool:
    """Whether :class:`_Encoder` writes ``value`` as an ``object`` node: an object of a plain
    class with attributes that is neither code nor a torch module. Only such an object of the
    fresh learner is ever filled in from a checkpoint."""
    torch = _torch()
    if _code_name(value) is not None or value is _MISSING:
        return False
    if torch is not None and isinstance(value, torch.nn.Module):
        return False
    return _plain_class(type(value)) and _attributes(value) is not None


def _plain_class(cls: type) -> bool:
    """Whether ``cls`` is a class written in Python over ``object`` alone (no builtin or
    extension type among its bases, whose state would not be in its attributes)."""
    heap = 1 << 9  # Py_TPFLAGS_HEAPTYPE: a class made by a class statement
    return all(base is object or base.__flags__ & heap for base in cls.__mro__)


def _attributes(value: Any) -> dict[str, Any] | None:
    """An object's attributes (its ``__dict__``, then its slots), ``None`` if it has neither."""
    found = dict(vars(value)) if "__dict__" in dir(type(value)) else None
    for cls in type(value).__mro__:
        for name in getattr(cls, "__slots__", ()):
            if name not in ("__dict__", "__weakref__") and hasattr(value, name):
                found = {} if found is None else found
                found.setdefault(name, getattr(value, name))
    return found


class _Decoder:
    """:class:`_Encoder`'s nodes as values again, each matched with the value at the same place
    of a fresh learner (``fresh``; :data:`_MISSING` where it has none): an object of the
    fresh learner's class there is filled in rather than made, code is the fresh learner's own
    (checked to be what the checkpoint names), a module takes the saved ``state_dict``.
    Everything else is made from the nodes: lists, dicts, arrays, tensors, generators. Raises
    :class:`CheckpointError` naming the first node that is malformed or does not fit."""

    def __init__(self, arrays: Mapping[str, np.ndarray]) -> None:
        self.arrays = arrays
        self.made: dict[int, Any] = {}  # node id -> value
        self.taken: set[int] = set()  # ids of the fresh objects filled in so far
        self.kinds = {
            "list": self._list, "tuple": self._tuple, "deque": self._deque, "dict": self._dict,
            "array": self._array_node, "tensor": self._tensor, "generator": self._generator,
            "torch_generator": self._torch_generator, "module": self._module,
            "code": self._code, "object": self._object,
        }  # fmt: skip

    def decode(self, node: Any, fresh: Any, path: str) -> Any:
        if node is None or type(node) in (bool, int, float, str):
            return node
        if type(node) is not dict or not isinstance(node.get("t"), str):
            raise CheckpointError(f"{path}: a malformed node ({type(node).__name__})")
        tag = node["t"]
        try:
            if tag == "ref":
                return self.made[node["id"]]
            if tag == "scalar":
                return self._array(node["key"], path)[()]
            if tag not in self.kinds:
                raise CheckpointError(f"{path}: a node of unknown kind {tag!r}")
            return self.kinds[tag](node, fresh, path)
        except CheckpointError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as e:
            why = str(e).strip().splitlines()[0] if str(e).strip() else ""
            what = f"{type(e).__name__}: {why}"
            raise CheckpointError(f"{path}: a malformed {tag!r} node ({what})") from None

    def _keep(self, node: dict[str, Any], value: Any) -> Any:
        node_id = node["id"]
        if type(node_id) is not int or node_id in self.made:
            raise CheckpointError(f"a node id {node_id!r} given twice or not a number")
        self.made[node_id] = value
        return value

    def _items(self, node: dict[str, Any], fresh: Any, path: str) -> list[Any]:
        items = node["items"]
        if type(items) is not list:
            raise CheckpointError(f"{path}: its items are not a list")
        like = fresh if type(fresh) in (list, tuple, collections.deque) else ()
        return [
            self.decode(v, like[i] if i < len(like) else _MISSING, f"{path}[{i}]")
            for i, v in enumerate(items)
        ]

    def _list(self, node: dict[str, Any], fresh: Any, path: str) -> list[Any]:
        made = self._keep(node, [])
        made.extend(self._items(node, fresh, path))
        return made

    def _tuple(self, node: dict[str, Any], fresh: Any, path: str) -> tuple[Any, ...]:
        return self._keep(node, tuple(self._items(node, fresh, path)))

    def _deque(self, node: dict[str, Any], fresh: Any, path: str) -> collections.deque:
        maxlen = node["maxlen"]
        if maxlen is not None and type(maxlen) is not int:
            raise CheckpointError(f"{path}: a deque's maxlen {maxlen!r}")
        made = self._keep(node, collections.deque(maxlen=maxlen))
        made.extend(self._items(node, fresh, path))
        return made

    def _dict(self, node: dict[str, Any], fresh: Any, path: str) -> dict[Any, Any]:
        made = self._keep(node, {})
        like = fresh if type(fresh) is dict else {}
        for pair in node["items"]:
            if type(pair) is not list or len(pair) != 2:
                raise CheckpointError(f"{path}: a dict item that is not a key and a value")
            key = self.decode(pair[0], _MISSING, f"{path} key")
            made[key] = self.decode(pair[1], like.get(key, _MISSING), f"{path}[{key!r}]")
        return made

    def _array(self, key: Any, path: str) -> np.ndarray:
        if type(key) is not str or key not in self.arrays:
            raise CheckpointError(f"{path}: names an array {key!r} the checkpoint has not")
        return self.arrays[key]

    def _array_node(self, node: dict[str, Any], fresh: Any, path: str) -> np.ndarray:
        return self._keep(node, self._array(node["key"], path).copy())

    def _tensor(self, node: dict[str, Any], fresh: Any, path: str) -> Any:
        import torch

        source = torch.from_numpy(self._array(node["key"], path).copy())
        stride = node["stride"]
        if type(stride) is list and _dense(list(source.shape), stride):
            tensor = torch.empty_strided(source.shape, stride, dtype=source.dtype)
            tensor.copy_(source)
        else:
            tensor = source.contiguous()
        requires_grad = node["requires_grad"]
        if type(requires_grad) is not bool or type(node["parameter"]) is not bool:
            raise CheckpointError(f"{path}: a tensor's flags are not true or false")
        if node["parameter"]:
            return self._keep(node, torch.nn.Parameter(tensor, requires_grad=requires_grad))
        return self._keep(node, tensor.requires_grad_(requires_grad))

    def _torch_generator(self, node: dict[str, Any], fresh: Any, path: str) -> Any:
        import torch

        state = self._array(node["key"], path)
        if state.dtype != np.uint8 or state.ndim != 1:
            raise CheckpointError(f"{path}: a torch generator state that is not bytes")
        generator = torch.Generator()
        generator.set_state(torch.from_numpy(state.copy()))
        return self._keep(node, generator)

    def _generator(self, node: dict[str, Any], fresh: Any, path: str) -> np.random.Generator:
        name = node["bit_generator"]
        if name not in _BIT_GENERATORS:
            raise CheckpointError(f"{path}: names a bit generator {name!r} numpy has not")
        seq = node["seed_seq"]
        if seq is None:
            seed_seq = np.random.SeedSequence()
        else:
            seed_seq = np.random.SeedSequence(
                _ints(seq["entropy"], path),
                spawn_key=tuple(_ints(seq["spawn_key"], path)),
                pool_size=_ints(seq["pool_size"], path),
                n_children_spawned=_ints(seq["n_children_spawned"], path),
            )
        bits = getattr(np.random, name)(seed_seq)
        bits.state = _Decoder(self.arrays).decode(node["state"], _MISSING, f"{path}.state")
        return self._keep(node, np.random.Generator(bits))

    def _module(self, node: dict[str, Any], fresh: Any, path: str) -> Any:
        import torch

        if not isinstance(fresh, torch.nn.Module) or _class_name(type(fresh)) != node["class"]:
            raise CheckpointError(
                f"{path}: a {node['class']} module where the learner built now has "
                f"{_described(fresh)} (a checkpoint of other code)"
            )
        if id(fresh) in self.taken:
            raise CheckpointError(f"{path}: a module the checkpoint holds twice")
        self.taken.add(id(fresh))
        self._keep(node, fresh)
        state = self.decode(node["state"], _MISSING, f"{path}.state_dict()")
        training = node["training"]
        modules = list(fresh.modules())
        if type(training) is not list or len(training) != len(modules):
            raise CheckpointError(f"{path}: its modules' training flags do not fit it")
        try:
            fresh.load_state_dict(state, strict=True)
        except (RuntimeError, TypeError, AttributeError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise CheckpointError(f"{path}: its state does not fit the module ({first})") from None
        for module, flag in zip(modules, training, strict=True):
            module.training = bool(flag)
        return fresh

    def _code(self, node: dict[str, Any], fresh: Any, path: str) -> Any:
        what = node["what"]
        if fresh is _MISSING or _code_name(fresh) != what:
            raise CheckpointError(
                f"{path}: the checkpoint has code there ({what}), which it does not hold; the "
                f"learner built now has {_described(fresh)} (a checkpoint of other code)"
            )
        return self._keep(node, fresh)

    def _object(self, node: dict[str, Any], fresh: Any, path: str) -> Any:
        name, attrs = node["class"], node["attrs"]
        if type(name) is not str or type(attrs) is not dict:
            raise CheckpointError(f"{path}: an object node without a class name and attributes")
        if _class_name(type(fresh)) == name and id(fresh) not in self.taken and _is_object(fresh):
            made = fresh
            missing = set(_attributes(fresh) or ()) - set(attrs)
            if missing:
                raise CheckpointError(
                    f"{path}: a {name} without {', '.join(sorted(missing))}, which the one built "
                    "now has (a checkpoint of other code)"
                )
        else:
            made = object.__new__(_data_class(name, path))
        self.taken.add(id(made))
        self._keep(node, made)
        for attr, value in attrs.items():
            _check_attribute(type(made), attr, path)
            current = (_attributes(made) or {}).get(attr, _MISSING) if made is fresh else _MISSING
            object.__setattr__(made, attr, self.decode(value, current, f"{path}.{attr}"))
        return made


def _ints(value: Any, path: str) -> Any:
    """An int or a list of ints from a node, as JSON gave them."""
    if type(value) is int or (type(value) is list and all(type(v) is int for v in value)):
        return value
    raise CheckpointError(f"{path}: {value!r} where a generator's seed has whole numbers")


def _dense(shape: list[int], stride: list[Any]) -> bool:
    """Whether ``stride`` lays ``shape`` out densely (C, Fortran or any order of the axes)."""
    if len(stride) != len(shape) or not all(type(s) is int and s >= 0 for s in stride):
        return False
    expected = 1
    for size, step in sorted(((n, s) for n, s in zip(shape, stride, strict=True) if n > 1),
                             key=lambda p: p[1]):  # fmt: skip
        if step != expected:
            return False
        expected *= size
    return True


def _data_class(name: str, path: str) -> type:
    """The class a checkpoint's object node names, if it is one of this package's, already
    imported (nothing is imported for it): the only classes whose objects a checkpoint makes,
    and without calling them (no ``__init__``, no ``__new__`` of theirs, no ``__setstate__``).
    Raises :class:`CheckpointError` for any other name."""
    module_name, _, qualname = name.partition(":")
    module = sys.modules.get(module_name) if module_name.startswith("hrl_trpo.") else None
    found: Any = module
    for part in qualname.split(".") if module is not None and qualname else ():
        found = vars(found).get(part) if part.isidentifier() else None
        if found is None:
            break
    if (
        not isinstance(found, type)
        or type(found) not in (type, abc.ABCMeta)
        or _class_name(found) != name
        or found.__new__ is not object.__new__
        or issubclass(found, BaseException)
    ):
        raise CheckpointError(
            f"{path}: names the class {name!r}, which is not a data class of hrl_trpo: a "
            "checkpoint makes no other objects"
        )
    return found


def _check_attribute(cls: type, name: Any, path: str) -> None:
    """An attribute a checkpoint may set: a plain name that the class defines as nothing but
    a slot or a default value (not a method or property: setting one would run, or hide, the
    class's code)."""
    if type(name) is not str or not name.isidentifier() or name.startswith("__"):
        raise CheckpointError(f"{path}: an attribute named {name!r}")
    defined = inspect.getattr_static(cls, name, None)
    if isinstance(defined, types.MemberDescriptorType):
        return
    if callable(defined) or hasattr(type(defined), "__get__"):
        raise CheckpointError(f"{path}.{name}: the class defines it as code (a method or property)")


def _described(value: Any) -> str:
    if value is _MISSING:
        return "nothing"
    return _code_name(value) or f"a {_class_name(type(value))}"


def _archive(state: bytes, arrays: Mapping[str, np.ndarray]) -> bytes:
    """``state.json`` and each array as ``<key>.npy`` in an uncompressed zip (numpy's ``.npz``
    layout), fixed timestamps: the same state gives the same bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as archive:
        archive.writestr(zipfile.ZipInfo(STATE_MEMBER, _ZIP_TIME), state)
        for key, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)
            archive.writestr(zipfile.ZipInfo(f"{key}.npy", _ZIP_TIME), member.getvalue())
    return buf.getvalue()


def _unarchive(path: Path, payload: bytes) -> tuple[Any, dict[str, np.ndarray]]:
    """:func:`_archive`'s state and arrays. Raises :class:`CheckpointError` for anything else
    in it: another member, a compressed one, an array of Python objects (which would be a
    pickle: never loaded), JSON that does not parse."""
    try:
        with zipfile.ZipFile(io.BytesIO(payload)) as archive:
            infos = archive.infolist()
            names = [info.filename for info in infos]
            if names.count(STATE_MEMBER) != 1 or len(set(names)) != len(names):
                raise CheckpointError(f"{path}: its archive holds no single {STATE_MEMBER}")
            arrays: dict[str, np.ndarray] = {}
            state: Any = None
            for info in infos:
                if info.compress_type != zipfile.ZIP_STORED or info.file_size > len(payload):
                    raise CheckpointError(f"{path}: {info.filename} is compressed")
                with archive.open(info) as member:
                    if info.filename == STATE_MEMBER:
                        state = json.loads(member.read().decode("utf-8"))
                        continue
                    match = _ARRAY_MEMBER.fullmatch(info.filename)
                    if match is None:
                        raise CheckpointError(f"{path}: holds {info.filename!r}, no array")
                    arrays[match.group(1)] = np.lib.format.read_array(member, allow_pickle=False)
    except CheckpointError:
        raise
    except Exception as e:  # zip, npy or JSON errors: not what save() writes
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(
            f"{path}: not a checkpoint's arrays and JSON ({type(e).__name__}: {first})"
        ) from None
    return state, arrays


@dataclass(frozen=True)
class RunState:
    """What a run directory holds.

    ``kind``: ``new`` (no log yet), ``finished``, ``failed`` (stopped at a bad value, or its job
    raised: ``error.txt``), ``partial`` (killed: no footer), or ``damaged``: a run that ended
    (``done.json``) whose log is not what it was then, a finished log that fails a checksum or
    lost its end, or a checkpoint that is damaged or of the pickle format. ``iterations``:
    iterations on record; ``checkpoint``: the iteration its checkpoint holds (``None``: none);
    ``config``: the log's config attachment (YAML); ``summary``: the last iteration's counters
    and mean return; ``closed``: the run ended (finished or failed; its log may be damaged)."""

    kind: str
    iterations: int = 0
    checkpoint: int | None = None
    detail: str = ""
    config: str | None = None
    summary: dict[str, float] | None = None
    closed: bool = False


def _cut_before_magic(path: Path, magic: bytes) -> bool:
    """Whether the log at ``path`` holds less than its opening magic bytes, and only the start
    of them: a run killed as it opened its log (no finished log is ever that short)."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(magic))
    except OSError:
        return False
    return len(head) < len(magic) and magic.startswith(head)


def inspect_run(directory: Path) -> RunState:
    """The :class:`RunState` of ``directory``, read from its ``done.json``, log, checkpoint and
    error file. A run whose ``done.json`` says it ended is finished or failed only while its log
    is the bytes it recorded, else damaged; so is a log without one that lost its end after
    the run closed it (:func:`hrl_trpo.logs.mcaplog.closing_began`), or that holds fewer
    messages than its checkpoint covers (it cannot go on from there)."""
    from hrl_trpo.logs.done import DoneError, log_problem, read_done
    from hrl_trpo.logs.mcaplog import MAGIC as MCAP_MAGIC
    from hrl_trpo.logs.mcaplog import McapLogError, check_continues, closing_began, read_run

    path = directory / METRICS_FILE
    error = directory / ERROR_FILE
    try:
        done = read_done(directory)
    except DoneError as e:
        return RunState("damaged", detail=str(e), closed=True)
    if done is not None and (problem := log_problem(directory, done)) is not None:
        why = f"{problem}; {DONE_FILE} says the run {done.ended} after {done.iterations} iterations"
        return RunState("damaged", done.iterations, detail=why, summary=done.summary, closed=True)
    reason = _error_reason(error) if error.exists() else ""
    if not path.exists():
        return RunState("failed" if reason else "new", detail=reason)
    if _cut_before_magic(path, MCAP_MAGIC):  # killed as it opened its log: nothing on record
        detail = reason or f"{path} was cut before its first bytes"
        return RunState("failed" if reason else "partial", detail=detail)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = read_run(path)
        with open(path, "rb") as f:
            raw = f.read()
        footer = raw.endswith(MCAP_MAGIC)  # a killed log ends mid-way, never in magic bytes
    except (McapLogError, OSError) as e:
        return RunState("damaged", detail=str(e))
    config = data.attachments.get("config.yaml")
    text = config.decode("utf-8", "replace") if config is not None else None
    it = data.iterations
    summary = None
    if len(it):
        last = it.iloc[-1]
        summary = {k: float(last[k]) for k in ("env_steps", "episodes", "return_mean", "wall_time")}
    state = {"iterations": len(it), "config": text, "summary": summary}
    if footer:
        if data.salvaged:
            return RunState("damaged", detail=data.problem or "", closed=True, **state)
        faults = data.tables.get(FAULT)
        if faults is not None and len(faults) and (faults["action"] == "failed").any():
            last = faults[faults["action"] == "failed"].iloc[-1]
            why = f"iteration {int(last['iteration'])}: bad value in an episode: {last['detail']}"
            return RunState("failed", detail=why, closed=True, **state)
        return RunState("finished", closed=True, **state)
    if closing_began(raw):
        why = f"{path} lost its end ({data.problem}) after the run closed it"
        return RunState("damaged", detail=why, closed=True, **state)
    try:
        found = _verified(directory)
        if found is not None:  # the log must hold what its checkpoint covers, to go on from it
            check_continues(path, found[1])
    except (CheckpointError, McapLogError) as e:
        return RunState("damaged", detail=str(e), **state)
    at = None if found is None else found[0]
    detail = reason or (data.problem or "")
    return RunState("failed" if reason else "partial", checkpoint=at, detail=detail, **state)


def check_resume(cfg: DictConfig, out_dir: Path) -> RunState | None:
    """What ``resume=true`` would continue in ``out_dir`` (``None``: nothing there, a fresh
    start), touching nothing. Raises :class:`hrl_trpo.shared.UserError` for a run of another
    config, or a damaged one (one that ended included: it is never re-run, its log never
    replaced)."""
    if not (out_dir / METRICS_FILE).exists() and not (out_dir / DONE_FILE).exists():
        return None
    state = inspect_run(out_dir)
    _check_same_config(cfg, state.config, out_dir)
    if state.kind == "damaged" and not state.closed:
        try:
            peek(out_dir)
        except PickleCheckpointError as e:
            raise UserError(f"resume=true: {e}; nothing was changed") from None
        except CheckpointError:
            pass
    if state.kind == "damaged":
        what = (
            f"restore {METRICS_FILE} from a copy (a finished run is never re-run) or move the "
            "directory away to run it again"
            if state.closed
            else "move it away to run it again"
        )
        raise UserError(
            f"resume=true: the run in {str(out_dir)!r} is damaged ({state.detail}); nothing in "
            f"it was changed: {what}"
        )
    return state


def _check_same_config(cfg: DictConfig, logged: str | None, out_dir: Path) -> None:
    """Refuse to continue a run under another config than its own (keys of
    :data:`RECORD_FREE` aside; a key added since the run was logged must be at its default)."""
    if logged is None:
        return
    import yaml

    then = flatten_config(with_schema_defaults(yaml.safe_load(logged) or {}))
    now = flatten_config(OmegaConf.to_container(cfg, resolve=True))
    for key in sorted(then.keys() | now.keys()):
        if key not in RECORD_FREE and then.get(key) != now.get(key):
            raise UserError(
                f"resume=true: {str(out_dir)!r} holds a run of another config ({key}="
                f"{then.get(key)!r} there, {now.get(key)!r} now): resume it with its own command"
            )


def _error_reason(path: Path) -> str:
    """The last line of a job's traceback (``error.txt``): the exception and its message."""
    try:
        lines = [line for line in path.read_text("utf-8", "replace").splitlines() if line.strip()]
    except OSError:
        return "error.txt cannot be read"
    return lines[-1].strip() if lines else "failed (empty error.txt)"
