"""Issue 14, point 8: predictions hidden behind surfaces are not shown and never take a
click; a click next to a prediction marks where clicked; residuals of a few
hundredths of a pixel show (automatic exaggeration).

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/predictions.py /project/out/screens/predictions.png 150

The sample, solved; its boxes modelled by the user (three cube meshes).  On
IMG_05 the points behind the boxes are not predicted (and counted); a real
click 4 screen px from the prediction of a point hidden behind a box does not
mark that point; the residual vectors of marks with 0.01 px residuals are
drawn about 60 screen px long.
"""
import os
import sys

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402

BOXES = (((-0.25, -0.04, 0.0), (-0.06, 0.16, 0.12)), ((0.03, -0.19, 0.0), (0.27, 0.01, 0.08)),
         ((0.03, -0.19, 0.08), (0.14, 0.01, 0.18)))


def steps():
    import numpy as np
    area3d = yield from g.solved_sample()
    from addon import drawing, viewmath
    crp = bpy.context.scene.crp
    for lo, hi in BOXES:
        lo, hi = np.array(lo), np.array(hi)
        with g.override(area3d):
            bpy.ops.mesh.primitive_cube_add(location=tuple((lo + hi) / 2), scale=tuple((hi - lo) / 2))
    ph = crp.photos["IMG_05"]
    crp.settings.hide_occluded = False
    all_pred = drawing.overlay_geometry(crp, ph, want_epipolar=False)
    crp.settings.hide_occluded = True
    drawing._occ_cache.clear()
    geo = drawing.overlay_geometry(crp, ph, want_epipolar=False)
    g.check("hidden_predictions", len(geo["hidden"]) >= 3 and not set(geo["hidden"]) & set(geo["pred_names"]),
            f"{len(all_pred['pred_names'])} unmarked points project into IMG_05; {len(geo['hidden'])} behind the"
            f" boxes are hidden: {geo['hidden']}")
    area = g.image_editor()
    g.sidebar(area)
    g.show(area, "IMG_05")
    yield 1.0
    yield from g.open_tab(area)
    yield 0.5
    g.shot("image_editor_occluded_predictions_hidden.png", crop="1600x960+0+20")
    # a click next to a hidden point's prediction: not that point, and where clicked
    name = geo["hidden"][0]
    xy = all_pred["pred_xy"][all_pred["pred_names"].index(name)]
    sx, sy = g.photo_to_screen(area, ph, xy)
    n0 = len(ph.marks)
    g.click(sx + 4, sy, what="click next to a hidden prediction")
    yield 1.0
    new = ph.marks[len(ph.marks) - 1] if len(ph.marks) > n0 else None
    vm = drawing.view_map(g.region_of(area), drawing.photo_size(crp, ph))
    clicked = vm.region_to_px(np.array([sx + 4 - g.region_of(area).x,
                                        g.window().height - sy - g.region_of(area).y], float))
    g.check("hidden_prediction_takes_no_click", new is not None and new.point != name and
            np.hypot(new.x_px - clicked[0], new.y_px - clicked[1]) < 1.5 * vm.px_per_region_px(),
            f"new mark {new.point if new else None} at {(round(new.x_px, 1), round(new.y_px, 1)) if new else None},"
            f" the hidden prediction {name} at {np.round(xy, 1)}")
    with g.override(area):
        bpy.ops.ed.undo()
    yield 1.0
    crp = bpy.context.scene.crp  # data held across an undo is stale
    # sub-0.1 px residuals drawn long enough to see
    v = np.array([tuple(m.residual) for m in crp.photos["IMG_05"].marks if m.has_residual])
    vm = drawing.view_map(g.region_of(area), drawing.photo_size(crp, crp.photos["IMG_05"]))
    scale = viewmath.auto_residual_scale(v, vm.px_per_region_px())
    longest = np.quantile(np.hypot(v[:, 0], v[:, 1]), 0.95) * scale / vm.px_per_region_px()
    g.check("small_residuals_show", np.max(np.hypot(v[:, 0], v[:, 1])) < 0.1 and 40 <= longest <= 80,
            f"largest residual {np.max(np.hypot(v[:, 0], v[:, 1])):.3f} px drawn x{scale:.0f}: the 95th percentile "
            f"{longest:.0f} screen px long")
    g.shot("image_editor_small_residuals.png", crop="1600x960+0+20")
    yield 0.5


g.run(steps, "predictions", min_checks=3)
