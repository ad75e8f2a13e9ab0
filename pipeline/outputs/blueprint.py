"""The layout rerun's viewer opens ``run.rrd`` with: one tab per design (its signals, metrics
and matrices) and a comparison of all designs, on the trial timeline."""

from __future__ import annotations

from collections.abc import Mapping


def blueprint(designs: list[str], entities: Mapping[str, str], timeline: str):
    """The default blueprint for a recording with these designs and entities (entity path ->
    kind, as the recording wrote them), its time panel on ``timeline``."""
    import rerun.blueprint as rrb

    def present(paths):
        return [p for p in paths if p in entities]

    def contents(paths):
        return [f"+ /{p}" for p in paths]

    left = []
    for sub, title in (("metrics_log10", "log10 RMSE per trial"), ("metrics", "RMSE per trial")):
        paths = present([f"{d}/{sub}/rmse" for d in designs])
        if paths:
            left.append(rrb.TimeSeriesView(name=title, contents=contents(paths)))

    focus = "poilc" if "poilc" in designs else (designs[0] if designs else None)
    middle, right = [], []
    if focus is not None:
        label = focus.upper()
        yr = present([f"{focus}/profile/r", f"{focus}/profile/y", f"{focus}/profile/y_true"])
        yr += [
            p
            for p in entities
            if p.startswith((f"{focus}/profile/r/", f"{focus}/profile/y/", f"{focus}/profile/y_true/"))
        ]
        if yr:
            noisy = any(p.startswith(f"{focus}/profile/y_true") for p in yr)
            what = "y (measured), y_true vs r" if noisy else "y vs r"
            middle.append(rrb.BarChartView(name=f"{label} {what} over t (current trial)", contents=contents(yr)))
        e = present([f"{focus}/profile/e"]) + [p for p in entities if p.startswith(f"{focus}/profile/e/")]
        if e:
            middle.append(rrb.BarChartView(name=f"{label} e over t (current trial)", contents=contents(e)))
        wanted = [
            (f"{focus}/model/A", "A_k"),
            (f"{focus}/model/G", "G_k"),
            (f"{focus}/gain/L", "L_k"),
            (f"{focus}/model/Phi", "Phi_k"),
            (f"{focus}/plant/jacobian", "plant Jacobian"),
        ]
        for path, name in wanted:
            if entities.get(path) == "tensor":
                right.append(rrb.TensorView(origin=path, name=f"{label} {name}"))

    columns: list[rrb.Container | rrb.View] = [
        rrb.Vertical(*part) if len(part) > 1 else part[0] for part in (left, middle) if part
    ]
    if right:
        columns.append(rrb.Tabs(*right) if len(right) > 1 else right[0])
    if not columns:
        return rrb.Blueprint(rrb.TimePanel(timeline=timeline), auto_views=True)
    return rrb.Blueprint(rrb.Horizontal(*columns), rrb.TimePanel(timeline=timeline), auto_views=False)
