"""Validity regions: where Theorem 1's conditions hold, where V2 certifies, where the reduced
system is Hurwitz, and where the nonlinear closed loop actually converges, on two gain planes.

Each plane is a grid of cells; every cell is simulated from ``samples`` random initial states
(:data:`auvjax.studies.scenarios.BOX`), half without current and half with ``V_C`` up to
``vc_max``, and judged with the claims of :mod:`auvjax.studies.check`. A cell where the
conditions hold and any claim fails is a counterexample.
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..systems import theorem
from ..systems.params import Gains
from ..systems.schema import InvalidInput, finite_number, read_text
from ..systems.schema import seed as seed_value
from . import check
from .scenarios import vehicle_of
from .spec import grid_axis, table, unknown_keys

REGIONS = ("conditions", "V2_certifies", "hurwitz", "converges")


@dataclass(frozen=True)
class Plane:
    name: str
    x: str
    y: str
    xs: tuple[float, ...]
    ys: tuple[float, ...]
    fixed: dict  # the other gains / r_d; k2 tied to k1 m11/m22 when absent from the plane

    def cells(self, base: dict | None = None) -> pd.DataFrame:
        """One row per cell; ``k2`` not on the plane is tied to ``k1`` for the vehicle of ``base``."""
        grid = np.array(list(itertools.product(self.ys, self.xs)))
        df = pd.DataFrame({self.y: grid[:, 0], self.x: grid[:, 1]})
        for k, v in self.fixed.items():
            df[k] = v
        if "k2" not in df:
            v = vehicle_of(base or {})
            df["k2"] = df["k1"] * v.m11 / v.m22
        return df[["k1", "k2", "k3", "k4", "r_d"]]


GAIN_NAMES = ("k1", "k2", "k3", "k4", "r_d")


@dataclass(frozen=True)
class RegionSpec:
    name: str
    planes: tuple[Plane, ...]
    samples: int = 16
    vc_max: float = 0.3
    seed: int = 0


def parse(data: dict, name: str = "regions") -> RegionSpec:
    """Validate a regions spec (see ``sweeps/regions.toml``); raises :class:`InvalidInput`."""
    unknown_keys("", data, ("name", "check", "plane"))
    chk = table("[check]", data.get("check", {}))
    unknown_keys("[check].", chk, ("samples", "vc_max", "seed"))
    samples = int(finite_number("[check].samples", chk.get("samples", 16), integer=True))
    vc_max = float(finite_number("[check].vc_max", chk.get("vc_max", 0.3)))
    seed = seed_value("[check].seed", chk.get("seed", 0))
    if samples < 1 or vc_max < 0:
        raise InvalidInput("[check].samples must be >= 1 and [check].vc_max >= 0")
    planes_d = data.get("plane", [])
    if not isinstance(planes_d, list) or not planes_d:
        raise InvalidInput("a regions spec needs at least one [[plane]]")
    planes = []
    for i, p in enumerate(planes_d):
        where = f"[[plane]] #{i + 1}"
        p = table(where, p)
        unknown_keys(f"{where} ", p, ("name", "x", "y", "x_range", "y_range", "fixed"))
        x, y = p.get("x"), p.get("y")
        if x not in GAIN_NAMES or y not in GAIN_NAMES or x == y:
            raise InvalidInput(f"{where} x and y must be two different names of {', '.join(GAIN_NAMES)}")
        xs = grid_axis(x, p.get("x_range")).values
        ys = grid_axis(y, p.get("y_range")).values
        fixed = {
            k: float(finite_number(f"{where} fixed.{k}", v))
            for k, v in table(f"{where} fixed", p.get("fixed", {})).items()
        }
        unknown_keys(f"{where} fixed.", fixed, GAIN_NAMES)
        missing = [g for g in GAIN_NAMES if g not in (x, y, *fixed) and g != "k2"]
        if missing or x in fixed or y in fixed:
            raise InvalidInput(
                f"{where} must set each of k1, k3, k4, r_d once, as an axis or in fixed (k2 may be tied)"
            )
        if (
            any(v <= 0 for v in (*(ys if y == "r_d" else ()), *(xs if x == "r_d" else ())))
            or fixed.get("r_d", 1) <= 0
        ):
            raise InvalidInput(f"{where} r_d must be > 0 (the controller divides by r_d)")
        planes.append(Plane(str(p.get("name", f"plane{i + 1}")), x, y, xs, ys, fixed))
    return RegionSpec(str(data.get("name", name)), tuple(planes), samples, vc_max, seed)


def load(path) -> RegionSpec:
    path = Path(path)
    try:
        data = tomllib.loads(read_text(path, "spec"))
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInput(f"{path} is not valid TOML: {exc}") from None
    return parse(data, path.stem)


def theory(cells: pd.DataFrame, base: dict | None = None) -> pd.DataFrame:
    """Per cell: the conditions, the V2 certificate, Hurwitz (booleans), for the vehicle of ``base``."""
    gains = Gains(*(cells[k].to_numpy() for k in ("k1", "k2", "k3", "k4")))
    r_d = cells["r_d"].to_numpy()
    v = vehicle_of(base or {})
    return pd.DataFrame(
        {
            "conditions": theorem.all_hold(gains, r_d, v),
            "V2_certifies": theorem.v2_certifies(gains, r_d, v),
            "hurwitz": theorem.is_hurwitz(gains, r_d, v),
        }
    )


def tie_line(df: pd.DataFrame, base: dict | None = None, n: int = 400) -> tuple:
    """``(k1, k2, holds)`` along the line (10) across a (k1, k2) plane: where the conditions can hold."""
    v = vehicle_of(base or {})
    k1 = np.linspace(df["k1"].min(), df["k1"].max(), n)
    k2 = k1 * v.m11 / v.m22
    row = df.iloc[0]
    return k1, k2, theorem.all_hold(Gains(k1, k2, row["k3"], row["k4"]), row["r_d"], v)


def evaluate_plane(
    plane: Plane, samples: int = 16, vc_max: float = 0.3, seed: int = 0, base: dict | None = None, system=None
) -> pd.DataFrame:
    """One row per cell: the plane's inputs, the theory's regions, the empirical convergence rate
    (current-free cases that converge) and the counterexample flag, for the vehicle and ``u_d``
    of ``base``."""
    base = dict(base or {})
    cells = plane.cells(base)
    cfg = check.CheckConfig(samples=samples, seed=seed, vc_max=vc_max, zero_current_share=0.5, base=base)
    rng = np.random.default_rng(seed)
    per_case = cells.loc[cells.index.repeat(samples)].reset_index(drop=True)
    table_ = check.evaluate(check.draw_cases(rng, per_case, cfg), cfg, system)
    cell = np.repeat(np.arange(len(cells)), samples)
    zero = table_["V_C"] == 0
    converged = table_["bounded"] & (table_["final_pos_err"] <= cfg.tol_zero)
    rate = converged[zero].groupby(cell[zero.to_numpy()]).mean().reindex(range(len(cells)))
    failed = ~table_[list(check.CLAIMS)].all(axis=1)
    out = pd.concat([cells, theory(cells, base)], axis=1)
    out["converge_rate"] = rate.to_numpy()
    out["converges"] = out["converge_rate"] >= 1.0
    out["any_claim_failed"] = failed.groupby(cell).any().to_numpy()
    out["counterexample"] = out["conditions"] & out["any_claim_failed"]
    out["undecided_share"] = (~table_["decided"]).groupby(cell).mean().to_numpy()
    return out


def areas(df: pd.DataFrame) -> pd.DataFrame:
    """Share of the plane's cells in each region, and which region contains which."""
    rows = []
    for a in REGIONS:
        row = {"region": a, "share_of_plane": float(df[a].mean())}
        for b in REGIONS:
            row[f"inside_{b}"] = bool((~df[a] | df[b]).all()) if df[a].any() else None
        rows.append(row)
    return pd.DataFrame(rows)


def run_regions(spec: RegionSpec, base: dict | None = None, system=None) -> list[tuple[Plane, pd.DataFrame]]:
    """Every plane of ``spec`` evaluated (:func:`evaluate_plane`) for the vehicle of ``base``."""
    return [
        (plane, evaluate_plane(plane, spec.samples, spec.vc_max, spec.seed, base, system))
        for plane in spec.planes
    ]


def write(
    spec: RegionSpec, planes: list[tuple[Plane, pd.DataFrame]], out: Path, base: dict | None = None
) -> pd.DataFrame:
    """Per plane a CSV and a PNG (named after it), and ``areas.csv``: each region's share of each
    plane and which contains which. Returns the areas' table."""
    from ..viz import plots
    from .scenarios import vehicle_line

    base = dict(base or {})
    all_areas = []
    for plane, df in planes:
        df.to_csv(out / f"{plane.name}.csv", index=False, float_format="%.6g")
        a = areas(df)
        a.insert(0, "plane", plane.name)
        all_areas.append(a)
        fixed = ", ".join(f"{k}={v:g}" for k, v in plane.fixed.items())
        tied = "" if "k2" in (plane.x, plane.y, *plane.fixed) else ", k2 tied"
        title = (
            f"{plane.x} x {plane.y} ({fixed}{tied}): {spec.samples} random initial states per cell, "
            f"half with V_C <= {spec.vc_max:g} m/s;\n{int(df['counterexample'].sum())} counterexample cells; "
            f"{vehicle_line(base)}"
        )
        line = tie_line(df, base) if (plane.x, plane.y) == ("k1", "k2") else None
        fig, _ = plots.regions(df, plane.x, plane.y, title, tie_line=line)
        plots.save(fig, out / f"{plane.name}.png")
    table_ = pd.concat(all_areas, ignore_index=True)
    table_.to_csv(out / "areas.csv", index=False, float_format="%.4g")
    return table_
