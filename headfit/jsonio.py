"""The one conversion of headfit's values to JSON: numpy arrays and scalars, paths, dataclasses.

:func:`jsonable` copies a tree into plain values (for trees whose keys may be numpy values);
:func:`json_default` is ``json.dumps``'s ``default=`` and converts while encoding, without a
copy. Both give the same values.

Examples
--------
>>> import json, numpy as np
>>> jsonable({np.int64(1): np.arange(2)})
{'1': [0, 1]}
>>> json.dumps({"x": np.float32(0.5)}, default=json_default)
'{"x": 0.5}'
"""

from __future__ import annotations

import dataclasses
from pathlib import PurePath

import numpy as np


def json_default(o):
    """``json.dumps``'s ``default``: numpy arrays and scalars as plain values, paths as strings,
    dataclasses as dicts (float subclasses such as np.float64 never get here: json writes them
    as floats, as it writes ``float(x)``)."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, PurePath):
        return str(o)
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    raise TypeError(f"Object of type {type(o).__name__} is not JSON serializable")


def jsonable(o):
    """A copy of ``o`` that ``json.dumps`` takes: string keys, and :func:`json_default`'s values."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, (np.ndarray, np.generic, PurePath)) or (dataclasses.is_dataclass(o) and not isinstance(o, type)):
        return jsonable(json_default(o))
    return o
