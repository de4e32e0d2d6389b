"""Mutation check: do the fast tests catch deliberate mistakes in the core formulas and options?

    .venv/bin/python -m tools.mutation_check             # every mutant, one at a time
    .venv/bin/python -m tools.mutation_check --list      # the mutants and whether they apply
    .venv/bin/python -m tools.mutation_check --only haze-sign fall-speed --jobs 2

Each mutant below replaces one exact piece of code (``old``, which must occur exactly once in its
file) by a deliberate mistake (``new``) and names the pytest arguments (node ids, files, ``-k``
expressions) of the fast tests that should catch it. The check copies the repository once per
worker into a temporary folder (never touching the working tree), applies one mutant at a time
there, runs ``pytest -x -q -p no:cacheprovider <tests>`` with the venv's Python, and restores the
file byte for byte. A mutant is

    killed    pytest failed (exit code 1): the tests caught the mistake;
    SURVIVED  pytest passed (exit code 0): the tests let the mistake through;
    ERROR     anything else: ``old`` not found exactly once (the code moved: update the list),
              no tests collected (5), a collection or usage error (2-4), a timeout, or (with
              --baseline) the tests failing without the mutant too.

It prints a table and exits 1 if any mutant survived or errored, else 0.

When code moves, update ``file`` and ``old`` here (``--list`` shows which no longer apply). When
a new formula or option matters, add a mutant and the tests that catch it.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@dataclasses.dataclass(frozen=True)
class Mutant:
    id: str
    description: str
    file: str                   # relative to the repository root
    old: str                    # exact text, found exactly once in the file
    new: str
    tests: tuple[str, ...]      # pytest arguments: node ids, files, "-k", "expr"


# --- The mutants ------------------------------------------------------------------------------
# Physics paths are stable; bpy-side files may move in the redesign (update file/old then).

def _in(test_file: str, *names: str) -> tuple[str, ...]:
    """pytest node ids of tests in one file."""
    return tuple(f"{test_file}::{n}" for n in names)


MUTANTS: tuple[Mutant, ...] = (
    # The seven mistakes the suite already caught before issue 16.
    Mutant("cie-luminance", "CIE overcast luminance L = Lz (1 + 2 sin g)/3 with 2 -> 1",
           "rain_addon/physics/sky.py",
           "return zenith_luminance(E) * (1.0 + 2.0 * s) / 3.0",
           "return zenith_luminance(E) * (1.0 + 1.0 * s) / 3.0",
           _in("tests/physics/test_sky.py", "test_zenith_and_horizon_luminance",
               "test_overcast_sky_integrates_to_its_illuminance")),
    Mutant("haze-sign", "haze fraction f = 1 - e^(-sigma d) with its sign flipped (airlight "
           "subtracted)",
           "rain_addon/physics/haze.py",
           "T, f = np.exp(-x), -np.expm1(-x)",
           "T, f = np.exp(-x), np.expm1(-x)",
           _in("tests/physics/test_haze.py", "test_formula_matches_closed_form_and_keeps_alpha",
               "test_tiny_sigma_d_is_accurate_to_float64")),
    Mutant("fall-speed", "terminal fall speed 9.65 - 10.3 e^(-0.6 D) with 0.6 -> 0.5",
           "rain_addon/physics/drop_physics.py",
           "9.65 - 10.3 * np.exp(-0.6 * np.asarray(d_mm, np.float64))",
           "9.65 - 10.3 * np.exp(-0.5 * np.asarray(d_mm, np.float64))",
           _in("tests/physics/test_drops.py", "test_fall_speed_against_gunn_kinzer",
               "test_bins_speed_error_and_width")),
    Mutant("rain-shadow", "rain-shadow culling off: every point counts as open to the rain",
           "rain_addon/physics/rainshadow.py",
           "return P[:, 2] > self.blocker_height(P)",
           "return np.ones(len(P), bool)",
           _in("tests/physics/test_drops.py", "test_rainshadow_columns_and_lookup",
               "test_direction_classes_and_shadow_set")),
    Mutant("luminous-efficacy", "luminous efficacy of the overcast sky 110 -> 100 lm/W",
           "rain_addon/physics/photometry.py",
           "LUMINOUS_EFFICACY = 110.0",
           "LUMINOUS_EFFICACY = 100.0",
           _in("tests/physics/test_haze.py", "test_photometric_scale_and_exposure",
               "test_k_s_is_isotropic_phase_times_full_sky_radiance_integral")),
    Mutant("compositor-node", "compositor haze 1 - T = 2t/(1 + t) with the ADD node made "
           "SUBTRACT",
           "rain_addon/blender/compositor.py",
           'math("ADD", t, 1.0, (50, 50))',
           'math("SUBTRACT", t, 1.0, (50, 50))',
           _in("tests/blender/test_compositor.py", "test_render_matches_numpy_reference")),
    Mutant("cloud-base", "cloud-base height 1500 R^-0.28 with the exponent -0.28 -> -0.2",
           "rain_addon/physics/sky.py",
           "1500.0 * p.rain_rate ** -0.28",
           "1500.0 * p.rain_rate ** -0.2",
           _in("tests/physics/test_sky.py", "test_cloud_base_clamps_and_fixed")),

    # Issue 16's six ((b) and (c) once for each bake), each against the tests written for it.
    # (a) The estimator against an independent quadrature of the attenuated sky, and Cycles:
    Mutant("tau-one", "illuminance estimator ignores the rain's transmittance (tau = 1)",
           "rain_addon/physics/illuminance.py",
           "tau = transmittance(z[:, None], dirs[None, :, 2], sigma, H_abs)",
           "tau = np.ones((len(z), M))",
           ("tests/blender/test_references.py::test_direct_estimate_in_rain_matches_the_closed_form",
            "tests/blender/test_references.py::"
            "test_cycles_probe_under_a_roof_edge_in_rain_matches_the_estimate")),
    # (b), (c) The reported error_rms against the error measured at independent points:
    Mutant("error-x2-uniform", "uniform bake reports twice its error estimate",
           "rain_addon/blender/bake.py",
           '"error_rms": float(np.hypot(qmc_rms, interp_rms)),',
           '"error_rms": 2.0 * float(np.hypot(qmc_rms, interp_rms)),',
           ("tests/blender/test_references.py::"
            "test_map_by_a_wall_in_rain_matches_the_closed_form[UNIFORM-4.0]",
            "tests/blender/test_ambient_map_bake.py::"
            "test_uniform_error_estimate_matches_measurement")),
    Mutant("error-x2-adaptive", "adaptive bake reports twice its error estimate",
           "rain_addon/blender/bake_adaptive.py",
           'return {"error_rms": rms, "error_max_check": worst,',
           'return {"error_rms": 2.0 * rms, "error_max_check": worst,',
           ("tests/blender/test_references.py::"
            "test_map_by_a_wall_in_rain_matches_the_closed_form[ADAPTIVE-4.0]",
            "tests/blender/test_adaptive_bake.py::"
            "test_canyon_error_estimate_matches_measurement")),
    Mutant("error-x055-uniform", "uniform bake reports 0.55 of its error estimate",
           "rain_addon/blender/bake.py",
           '"error_rms": float(np.hypot(qmc_rms, interp_rms)),',
           '"error_rms": 0.55 * float(np.hypot(qmc_rms, interp_rms)),',
           ("tests/blender/test_references.py::"
            "test_map_by_a_wall_in_rain_matches_the_closed_form[UNIFORM-4.0]",
            "tests/blender/test_ambient_map_bake.py::"
            "test_uniform_error_estimate_matches_measurement")),
    Mutant("error-x055-adaptive", "adaptive bake reports 0.55 of its error estimate",
           "rain_addon/blender/bake_adaptive.py",
           'return {"error_rms": rms, "error_max_check": worst,',
           'return {"error_rms": 0.55 * rms, "error_max_check": worst,',
           ("tests/blender/test_references.py::"
            "test_map_by_a_wall_in_rain_matches_the_closed_form[ADAPTIVE-4.0]",
            "tests/blender/test_adaptive_bake.py::"
            "test_canyon_error_estimate_matches_measurement")),
    # (d)-(f) Several --preset in order; the --bake default bakes a missing or stale map and
    # keeps a fresh one (through the CLI, read back from the saved .blend):
    Mutant("preset-last-only", "batch --preset applies only the last of several presets",
           "rain_addon/batch.py",
           "for ref in args.preset:",
           "for ref in args.preset[-1:]:",
           _in("tests/blender/test_batch.py", "test_several_presets_all_apply_later_ones_win")),
    Mutant("bake-default-never", "batch without --bake/--no-bake never bakes",
           "rain_addon/batch.py",
           'bake = status["state"] != "fresh"',
           "bake = False",
           _in("tests/blender/test_batch.py", "test_default_bakes_a_missing_map")),
    Mutant("bake-default-always", "batch without --bake/--no-bake always bakes, even a fresh "
           "map",
           "rain_addon/batch.py",
           'bake = status["state"] != "fresh"',
           "bake = True",
           _in("tests/blender/test_batch.py", "test_default_keeps_a_fresh_map")),
    # Issue 11's one declaration per setting: limits compared as the property stores them, and a
    # setting's change reaching exactly the parts that depend on it.
    Mutant("float32-limits", "setting limits compared in double instead of float32",
           "rain_addon/physics/settings_table.py",
           "return (lo is None or x >= _f32(lo)) and (hi is None or x <= _f32(hi))",
           "return (lo is None or v >= lo) and (hi is None or v <= hi)",
           ("tests/physics/test_settings_table.py::"
            "test_every_storable_limit_validates_and_the_next_float32_does_not",)),
    Mutant("hook-deps", "the direction count no longer updates the haze",
           "rain_addon/physics/settings_table.py",
           'depends=frozenset({"map", "haze"}), panel=(Place("map", 80),)),',
           'depends=frozenset({"map"}), panel=(Place("map", 80),)),',
           _in("tests/blender/test_settings.py",
               "test_haze_values_need_only_the_haze_dependencies")),

    # Issue 13 items 4-6: units, the ground, instances, outside the map.
    Mutant("units-ignored", "scene coordinates taken as metres whatever the unit scale",
           "rain_addon/blender/units.py",
           "return x * s if np.isscalar(x) else np.asarray(x, np.float64) * s",
           "return x if np.isscalar(x) else np.asarray(x, np.float64)",
           _in("tests/blender/test_units.py",
               "test_open_sky_at_the_ground_is_the_closed_form_at_any_scale")),
    Mutant("ground-never-detected", "Ground on Detect never detects (Ground Level as set)",
           "rain_addon/blender/ground.py",
           "return dataclasses.replace(p, ground_level=as_stored(scene, z)), True",
           "return p, False",
           _in("tests/blender/test_units.py", "test_the_ground_is_detected_under_the_camera")),
    Mutant("instance-key-by-name", "instance meshes cached by object name only",
           "rain_addon/blender/geometry.py",
           "return (ob.name, ob.type, is_instance, d.session_uid, d.as_pointer()) + counts",
           "return (ob.name, ob.type, is_instance)",
           _in("tests/blender/test_instances.py",
               "test_geometry_nodes_instances_of_several_meshes_are_the_realized_geometry")),
    Mutant("box-test-zero-component", "the casting loop's box test divides by a zero direction "
           "component (issue 14's per-axis slabs without their guard)",
           "rain_addon/blender/geometry.py",
           "D = np.where(D == 0.0, 1e-300, D)",
           "D = D + 0.0",
           _in("tests/blender/test_occluder.py",
               "test_box_test_lengths_match_the_slab_reference")),
    Mutant("outside-lit-by-the-edge", "streaks outside the map take the map's edge value",
           "rain_addon/blender/sky_light.py",
           "        if out.any():\n            E[out] = _direct(",
           "        if False:\n            E[out] = _direct(",
           _in("tests/blender/test_streaks.py",
               "test_drops_outside_the_map_are_lit_by_direct_casts")),

    # Issue 13's EEVEE items: the streak mesh's bounds, the streak material, Workbench refused.
    Mutant("streak-bounds-stale", "write_mesh no longer tags the positions changed (the bounds "
           "EEVEE culls by stay stale)",
           "rain_addon/blender/streaks.py",
           "me.vertices[0].co = me.vertices[0].co",
           "me.vertices[0]",
           _in("tests/blender/test_eevee.py", "test_mesh_bounds_follow_the_streaks")),
    Mutant("streak-dithered", "streak material dithered in EEVEE instead of blended",
           "rain_addon/blender/streak_material.py",
           '("surface_render_method", "BLENDED")',
           '("surface_render_method", "DITHERED")',
           _in("tests/blender/test_eevee.py", "test_streak_material_blends_in_eevee")),
    Mutant("engine-any", "set-up accepts any render engine (Workbench too)",
           "rain_addon/blender/engine.py",
           "if engine in SUPPORTED:",
           "if True:",
           _in("tests/blender/test_eevee.py",
               "test_workbench_is_refused_before_anything_changes")),

    # Issue 13 item 3 (a long camera move): the region, the pace, the pilot estimate.
    Mutant("region-box", "the near-region bake covers the frames' bounding box again",
           "rain_addon/blender/bake_common.py",
           "    return lo, hi, region\n",
           "    return lo, hi, None\n",
           _in("tests/blender/test_flight.py",
               "test_map_covers_the_frames_near_regions_not_their_box",
               "test_a_diagonal_flight_costs_what_the_axis_aligned_one_does")),
    Mutant("pace-x50", "casting steps 50x longer than STEP_SECONDS",
           "rain_addon/blender/bake_common.py",
           "self.rate * STEP_SECONDS / m",
           "50.0 * self.rate * STEP_SECONDS / m",
           _in("tests/blender/test_flight.py",
               "test_a_step_is_what_the_measured_speed_casts_in_step_seconds")),
    Mutant("pilot-no-share", "the pilot counts shared points whole (the estimate runs high)",
           "rain_addon/blender/bake_adaptive.py",
           "np.sum(0.5 ** on_face * (known[4] - 1.0))",
           "np.sum(known[4] - 1.0)",
           _in("tests/blender/test_flight.py",
               "test_estimate_progress_and_chunks_of_a_bake_of_a_few_seconds")
           + _in("tests/blender/test_adaptive_bake.py",
                 "test_pilot_extrapolates_an_unbudgeted_bake")),

    # Issue 14: the streaks as passes of the picture layer.
    Mutant("streak-airlight", "the haze gives the streaks' pixels the full airlight (its Alpha "
           "from Render Layers, not (1 - a) alpha)",
           "rain_addon/blender/streak_slot.py",
           'L.new(ax, node.inputs["Alpha"])',
           'L.new(rl.outputs["Alpha"], node.inputs["Alpha"])',
           _in("tests/blender/test_streak_layer.py",
               "test_cycles_composite_is_the_closed_form_with_the_denoiser_on")),
    Mutant("streak-every-layer", "the rain renders in every view layer, not the picture's only",
           "rain_addon/blender/streak_layer.py",
           '_set(lc, "exclude", other != vl)',
           '_set(lc, "exclude", False)',
           _in("tests/blender/test_streak_layer.py",
               "test_only_the_picture_layer_renders_the_streaks")),
    Mutant("camera-sky", "camera rays see the attenuated sky even with the haze on",
           "rain_addon/blender/world.py",
           'lp.outputs["Is Camera Ray"]',
           'lp.outputs["Is Shadow Ray"]',
           _in("tests/blender/test_streak_layer.py",
               "test_camera_rays_see_the_sky_as_the_hazed_render_shows_it")),

    # Issue 15: the scene's lights.
    Mutant("spot-blend-linear", "spot blend as a linear ramp instead of Cycles' smoothstep",
           "rain_addon/physics/lights.py",
           "return smoothstep((q_half - q) / width)",
           "return np.clip((q_half - q) / width, 0.0, 1.0)",
           _in("tests/physics/test_lights.py", "test_spot_cone_blend_and_extreme_cones")),
    Mutant("soft-falloff-off", "soft falloff E = I / (d^2 + r^2) without the radius",
           "rain_addon/physics/lights.py",
           "E = _intensity(light) / (d2 + r * r)",
           "E = _intensity(light) / d2",
           _in("tests/physics/test_lights.py",
               "test_point_light_radius_soft_hard_and_unnormalized")),
    Mutant("phase-reflection-halved", "the drop's reflected order at half its Fresnel power",
           "rain_addon/physics/drop_phase.py",
           "return R if p == 0 else",
           "return 0.5 * R if p == 0 else",
           _in("tests/physics/test_drop_phase.py",
               "test_reflection_is_the_mirror_sphere_closed_form")),
    Mutant("light-power-unscaled", "a light of a scene in other units keeps Blender's power",
           "rain_addon/physics/lights.py",
           "power = light.power * s * s if _power_per_area(light) else light.power",
           "power = light.power",
           _in("tests/physics/test_lights.py",
               "test_in_metres_lights_as_cycles_does_in_scene_units")),
    Mutant("light-cell-state-any", "a cell's agreed value from its lowest corner alone",
           "rain_addon/physics/light_shadow.py",
           "for a, b, c in _OFFSETS[1:]:",
           "for a, b, c in _OFFSETS[1:1]:",
           _in("tests/physics/test_light_shadow.py",
               "test_cells_agreed_values_answer_as_the_corners_do")),
    Mutant("shadow-refine-always-smooth", "every cut cell taken as a smooth penumbra",
           "rain_addon/physics/shadow_refine.py",
           "smooth = np.abs(V - _trilinear27(V[:, _CORNERS])).max(axis=1) <= SMOOTH_TOL",
           "smooth = np.abs(V - _trilinear27(V[:, _CORNERS])).max(axis=1) <= 1.0",
           _in("tests/physics/test_light_shadow.py",
               "test_refinement_resolves_a_penumbra_narrower_than_a_cell")),
    Mutant("shadow-whole-cell-state", "a cell blended as it is read from the state wrongly",
           "rain_addon/physics/light_shadow.py",
           "out[w] = _trilinear(g[w] - i0[w], self._corners(i0[w], flat.take(w)))",
           "out[w] = _trilinear(g[w] - i0[w], self._corners(i0[w], flat.take(w))[::-1])",
           _in("tests/physics/test_light_shadow.py",
               "test_refined_cells_answer_as_the_descent_written_out")),
    Mutant("shadow-refine-fast-path-child", "a known smooth cell answered from its first child",
           "rain_addon/physics/shadow_refine.py",
           "kid = base + o * half",
           "kid = base + 0 * half",
           _in("tests/physics/test_light_shadow.py",
               "test_refined_cells_answer_as_the_descent_written_out")),
    Mutant("shadow-refine-table-level", "a kept verdict read as the whole cell's",
           "rain_addon/physics/shadow_refine.py",
           "return np.where(known, code // _LEVEL, 0), np.where(known, code % _LEVEL, UNKNOWN)",
           "return np.where(known, 0, 0), np.where(known, code % _LEVEL, UNKNOWN)",
           _in("tests/physics/test_light_shadow.py",
               "test_refined_cells_answer_as_the_descent_written_out")),
    Mutant("shadow-refine-part-agreed", "corners agreeing on a part of a light kept as a verdict",
           "rain_addon/physics/shadow_refine.py",
           "return (lo == hi) & ((lo == 0.0) | (lo == 1.0))",
           "return lo == hi",
           _in("tests/physics/test_light_shadow.py",
               "test_corners_agreeing_on_a_part_of_the_light_answer_it_every_time")),
    Mutant("frame-lookup-lit-word", "a cell read as lit by every light wherever it is known",
           "rain_addon/physics/light_shadow.py",
           "lit |= np.where(st == 1.0, bit, lit.dtype.type(0))",
           "lit |= np.where(st >= 0.0, bit, lit.dtype.type(0))",
           _in("tests/physics/test_light_shadow.py",
               "test_one_frame_lookup_for_every_light_answers_as_each_lattice_does")),
    Mutant("skip-threshold-x2", "lights skipped up to twice the threshold",
           "rain_addon/physics/drop_lighting.py",
           "lim = (float(threshold) * total).astype(Y.dtype)",
           "lim = (2.0 * float(threshold) * total).astype(Y.dtype)",
           _in("tests/physics/test_light_shadow.py",
               "test_skipping_bounds_the_error_by_the_threshold")),
)

#: Seconds one mutant's tests may run before the mutant counts as an error.
DEFAULT_TIMEOUT_S = 900.0
#: Left out of the copies: VCS, environments, build and run outputs, caches.
COPY_IGNORE = (".git", ".venv", "out", "dist", "__pycache__", ".pytest_cache", ".ruff_cache",
               "*.pyc", "*.blend1")


# --- Machinery --------------------------------------------------------------------------------

class MutantError(Exception):
    """A mutant that cannot be applied (its ``old`` text is not found exactly once)."""


@dataclasses.dataclass
class Result:
    id: str
    description: str
    outcome: str                # "killed", "survived" or "error"
    seconds: float
    detail: str = ""


def count_old(root: str, m: Mutant) -> int:
    """How often the mutant's ``old`` text occurs in its file under root (-1: no such file)."""
    path = os.path.join(root, m.file)
    if not os.path.isfile(path):
        return -1
    with open(path, "rb") as f:
        return f.read().count(m.old.encode("utf-8"))


@contextlib.contextmanager
def applied(root: str, m: Mutant):
    """The mutant applied to its file under root for the duration; the original bytes are
    written back afterwards, whatever happens."""
    path = os.path.join(root, m.file)
    if not os.path.isfile(path):
        raise MutantError(f"{m.file} does not exist (the code moved: update the mutant list)")
    with open(path, "rb") as f:
        original = f.read()
    old, new = m.old.encode("utf-8"), m.new.encode("utf-8")
    n = original.count(old)
    if n != 1:
        raise MutantError(f"old text found {n} times in {m.file}, expected exactly once (the "
                          "code moved: update the mutant list)")
    try:
        with open(path, "wb") as f:
            f.write(original.replace(old, new, 1))
        yield path
    finally:
        with open(path, "wb") as f:
            f.write(original)


def copy_repository(src: str, dest_parent: str) -> str:
    """Copy the repository (without COPY_IGNORE) to dest_parent/repo; returns that path. The
    folder name must be an identifier: the repository root is a package (its __init__.py) and
    pytest imports it by its folder's name."""
    dest = os.path.join(dest_parent, "repo")
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns(*COPY_IGNORE), symlinks=True)
    return dest


def venv_python(root: str) -> str:
    """The repository's .venv Python if there is one, else the running interpreter."""
    p = os.path.join(root, ".venv", "bin", "python")
    return p if os.path.exists(p) else sys.executable


#: pytest processes running now (each in its own session), stopped on Ctrl-C.
_RUNNING: set = set()
_RUNNING_LOCK = threading.Lock()


def run_pytest(repo: str, tests, python: str, timeout: float, user_dir: str) -> tuple[int, str]:
    """pytest -x -q on ``tests`` in ``repo``: (exit code, last lines of its output); exit code
    None on a timeout (its whole process group is stopped)."""
    env = dict(os.environ, BLENDER_USER_RESOURCES=user_dir, PYTHONDONTWRITEBYTECODE="1")
    cmd = [python, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    proc = subprocess.Popen(cmd, cwd=repo, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    with _RUNNING_LOCK:
        _RUNNING.add(proc)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _stop(proc)
        out, _ = proc.communicate()
        return None, _tail(out)
    finally:
        with _RUNNING_LOCK:
            _RUNNING.discard(proc)
    return proc.returncode, _tail(out)


def _stop(proc) -> None:
    """Kill a pytest run and everything it started (its process group)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)


def _stop_all() -> None:
    with _RUNNING_LOCK:
        procs = list(_RUNNING)
    for proc in procs:
        _stop(proc)


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join((text or "").rstrip().splitlines()[-lines:])


def classify(code: int | None) -> tuple[str, str]:
    """(outcome, detail) of a pytest exit code with the mutant applied."""
    if code == 1:
        return "killed", ""
    if code == 0:
        return "survived", ""
    if code is None:
        return "error", "timed out"
    reason = {2: "interrupted (collection error?)", 3: "pytest internal error",
              4: "pytest usage error (a test id that does not exist?)",
              5: "no tests collected"}.get(code, "unexpected exit code")
    return "error", f"pytest exit code {code}: {reason}"


class _Workers:
    """One repository copy per worker, handed out to one mutant at a time."""

    def __init__(self, src: str, n: int, tmp: str):
        self._free = []
        self._lock = threading.Lock()
        for i in range(n):
            d = os.path.join(tmp, f"w{i}")
            os.makedirs(os.path.join(d, "user"))
            self._free.append((copy_repository(src, d), os.path.join(d, "user")))

    @contextlib.contextmanager
    def take(self):
        with self._lock:
            w = self._free.pop()
        try:
            yield w
        finally:
            with self._lock:
                self._free.append(w)


def check_one(m: Mutant, workers: _Workers, python: str, timeout: float,
              baseline: dict) -> Result:
    """Apply one mutant in a free copy, run its tests, restore."""
    t = time.perf_counter()
    with workers.take() as (repo, user):
        try:
            with applied(repo, m):
                code, out = run_pytest(repo, m.tests, python, timeout, user)
        except MutantError as e:
            return Result(m.id, m.description, "error", time.perf_counter() - t, str(e))
    outcome, detail = classify(code)
    base = baseline.get(m.tests)
    if outcome == "killed" and base is not None and base != 0:
        outcome, detail = "error", f"the tests fail without the mutant too (exit code {base})"
    if outcome == "error" and out:
        detail += "\n" + out
    return Result(m.id, m.description, outcome, time.perf_counter() - t, detail)


def check(mutants, src: str = ROOT, jobs: int = 1, timeout: float = DEFAULT_TIMEOUT_S,
          baseline: bool = False, python: str | None = None, log=None) -> list[Result]:
    """Run every mutant (``jobs`` at a time) against copies of src; results in list order."""
    python = python or venv_python(src)
    log = log or (lambda msg: None)
    with tempfile.TemporaryDirectory(prefix="rain_mutation_") as tmp:
        workers = _Workers(src, max(1, jobs), tmp)
        base = _baselines(mutants, src, workers, python, timeout, jobs, log) if baseline else {}
        ex = concurrent.futures.ThreadPoolExecutor(max(1, jobs))
        futs = [ex.submit(check_one, m, workers, python, timeout, base) for m in mutants]
        out = []
        try:
            for m, f in zip(mutants, futs):
                out.append(f.result())
                log(f"{m.id}: {out[-1].outcome} ({out[-1].seconds:.1f} s)")
        except BaseException:          # Ctrl-C: the runs are in their own sessions
            for f in futs:
                f.cancel()
            _stop_all()
            raise
        finally:
            ex.shutdown(wait=True)
    return out


def _baselines(mutants, src, workers, python, timeout, jobs, log) -> dict:
    """Exit code of each distinct test selection without any mutant (0 expected)."""
    sels = list(dict.fromkeys(m.tests for m in mutants if count_old(src, m) == 1))

    def one(tests):
        with workers.take() as (repo, user):
            return run_pytest(repo, tests, python, timeout, user)[0]

    with concurrent.futures.ThreadPoolExecutor(max(1, jobs)) as ex:
        try:
            codes = dict(zip(sels, ex.map(one, sels)))
        except BaseException:          # Ctrl-C: the runs are in their own sessions
            _stop_all()
            raise
    for tests, code in codes.items():
        if code != 0:
            log(f"baseline: {' '.join(tests)} -> exit code {code} without any mutant")
    return codes


def format_table(results) -> str:
    w_id = max([len("id")] + [len(r.id) for r in results])
    w_d = max([len("description")] + [len(r.description) for r in results])
    lines = [f"{'id':<{w_id}}  {'description':<{w_d}}  {'result':<8}  {'seconds':>7}"]
    for r in results:
        word = {"killed": "killed", "survived": "SURVIVED", "error": "ERROR"}[r.outcome]
        lines.append(f"{r.id:<{w_id}}  {r.description:<{w_d}}  {word:<8}  {r.seconds:7.1f}")
    for r in results:
        if r.outcome != "killed" and r.detail:
            lines.append(f"\n{r.id}: {r.outcome}: " + r.detail.replace("\n", "\n    "))
    return "\n".join(lines)


def format_list(mutants, root: str = ROOT) -> str:
    lines = []
    for m in mutants:
        n = count_old(root, m)
        state = ("applies" if n == 1 else "NO SUCH FILE" if n == -1
                 else f"OLD TEXT FOUND {n} TIMES")
        lines.append(f"{m.id}: {m.description}\n    {m.file} ({state})\n    tests: "
                     + " ".join(m.tests))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.mutation_check",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--only", nargs="+", metavar="ID", help="run only these mutants")
    ap.add_argument("--jobs", type=int, default=1,
                    help="mutants run at once, each in its own copy (default 1)")
    ap.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                    help=f"seconds per mutant (default {DEFAULT_TIMEOUT_S:g})")
    ap.add_argument("--baseline", action="store_true",
                    help="first run each test selection without any mutant: a selection that "
                    "fails already makes its mutants errors, not kills")
    args = ap.parse_args(argv)
    mutants = list(MUTANTS)
    if args.only:
        known = {m.id for m in MUTANTS}
        unknown = [i for i in args.only if i not in known]
        if unknown:
            ap.error(f"unknown mutant id(s): {', '.join(unknown)}; see --list")
        mutants = [m for m in MUTANTS if m.id in args.only]
    if args.jobs < 1:
        ap.error("--jobs must be at least 1")
    if args.list:
        print(format_list(mutants))
        return 0
    say = lambda msg: print(msg, file=sys.stderr, flush=True)
    t = time.perf_counter()
    try:
        results = check(mutants, jobs=args.jobs, timeout=args.timeout,
                        baseline=args.baseline, log=say)
    except KeyboardInterrupt:
        say("interrupted: the test runs are stopped, the working tree was never touched")
        return 130
    print(format_table(results))
    bad = [r for r in results if r.outcome != "killed"]
    print(f"\n{len(results) - len(bad)} of {len(results)} mutants killed"
          + (f"; {len(bad)} not: {', '.join(r.id for r in bad)}" if bad else "")
          + f" ({time.perf_counter() - t:.0f} s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
