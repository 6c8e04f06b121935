"""Writing a design as a run sheet (the format is in ``engine.doe.csvio``, which reads it back).

Kept apart from the reader so that :meth:`Design.write_csv` can use it without an import cycle:
this module needs nothing of ``engine.doe.designs`` at run time.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from engine.doe.errors import DoeError
from engine.doe.factors import factor_label
from engine.doe.jsonsafe import json_safe, tidy

if TYPE_CHECKING:
    from engine.doe.designs import Design

_MAGIC = "# demcal design v1"
_META_COLUMNS = ("run", "std", "type")


def design_csv_text(design: Design, responses: Sequence[str] = ("angle",)) -> str:
    """The CSV text of :func:`write_design_csv`."""
    buf = io.StringIO()
    buf.write(_MAGIC + "\n")
    buf.write(f"# kind: {design.kind}\n")
    for j, f in enumerate(design.factors):
        buf.write(f"# factor: {factor_label(j)} {f.name} low={f.low!r} high={f.high!r}\n")
    for name, value in design.fixed.items():
        buf.write(f"# fixed: {name}={value!r}\n")
    buf.write("# info: " + json.dumps(json_safe(design.info), sort_keys=True) + "\n")
    cols = list(dict.fromkeys([*design.responses, *responses]))
    for name in cols:
        if name in design.factor_names or name in _META_COLUMNS:
            raise DoeError(name, "a response column may not reuse a factor or meta column name")
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([*_META_COLUMNS, *design.factor_names, *cols])
    nat = design.natural
    for i in range(design.n_runs):
        values = []
        for name in cols:
            v = design.responses.get(name)
            values.append("" if v is None or not np.isfinite(v[i]) else repr(float(v[i])))
        writer.writerow(
            [
                int(design.run_order[i]),
                int(design.std_order[i]),
                design.point_types[i],
                *[repr(tidy(x)) for x in nat[i]],
                *values,
            ]
        )
    return buf.getvalue()


def write_design_csv(
    design: Design, path: str | Path, responses: Sequence[str] = ("angle",)
) -> Path:
    """Write ``design`` as a run sheet with empty response column(s) ``responses``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(design_csv_text(design, responses), encoding="utf-8")
    return p
