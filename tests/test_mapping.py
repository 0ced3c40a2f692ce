"""Pose graph, loop closure and map outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from slamkit.core.geometry import se3, se3_inverse
from slamkit.io.trajectory import read_tum
from slamkit.mapping.voxel_map import VoxelMap
from slamkit.session.session import Session
from slamkit.testing import resolve, run_synthetic


def _backend(*overrides):
    return resolve(["source.type=synthetic", "backend.type=gtsam", *overrides]).stage("backend").build()


def _square_loop(n=16):
    """Keyframe poses around a 2 m square (closed), camera-to-world."""
    poses = []
    for i in range(n):
        yaw = 2 * np.pi * i / n
        poses.append(se3(Rotation.from_euler("z", yaw).as_matrix(), [np.cos(yaw), np.sin(yaw), 0.1 * np.sin(2 * yaw)]))
    return poses


INFO = np.diag([1 / 0.01**2] * 3 + [1 / 0.02**2] * 3)


def _odometry_edges(backend, truth, rng, noise=(0.01, 0.02)):
    for i, T in enumerate(truth):
        backend.add_keyframe(i, T if i == 0 else backend.poses()[i - 1] @ _noisy(se3_inverse(truth[i - 1]) @ T, rng, noise))
        if i:
            backend.add_edge(i - 1, i, _noisy(se3_inverse(truth[i - 1]) @ T, rng, noise), INFO, "odometry")
        backend.update()


def _noisy(T, rng, noise):
    return T @ se3(Rotation.from_rotvec(rng.normal(0, noise[0], 3)).as_matrix(), rng.normal(0, noise[1], 3))


def _ate(poses, truth):
    return float(np.sqrt(np.mean([np.sum((poses[i][:3, 3] - T[:3, 3]) ** 2) for i, T in enumerate(truth)])))


def test_gtsam_recovers_perturbed_graph_with_loop_edge():
    rng = np.random.default_rng(0)
    truth = _square_loop()
    b = _backend()
    _odometry_edges(b, truth, rng)
    drifted = _ate(b.poses(), truth)
    b.add_edge(0, len(truth) - 1, se3_inverse(truth[0]) @ truth[-1], INFO, "loop")
    b.update()
    final = b.finalize()
    assert _ate(final, truth) < 0.5 * drifted, (drifted, _ate(final, truth))
    np.testing.assert_allclose(final[0], truth[0], atol=1e-6)  # gauge fixed at the first keyframe


def test_false_loop_is_absorbed_by_the_robust_kernel():
    truth = _square_loop()
    good_edge = se3_inverse(truth[0]) @ truth[-1]
    wrong = se3_inverse(truth[3]) @ truth[11] @ se3(np.eye(3), [1.0, -0.8, 0.3])  # a 1.3 m wrong loop closure
    results = {}
    for label, kernel, edges in (("clean", "cauchy", []), ("cauchy", "cauchy", [wrong]), ("none", "none", [wrong])):
        b = _backend(f"backend.loop_robust={kernel}")
        _odometry_edges(b, truth, np.random.default_rng(1))
        b.add_edge(0, len(truth) - 1, good_edge, INFO, "loop")
        for e in edges:
            b.add_edge(3, 11, e, INFO, "loop")
        results[label] = _ate(b.finalize(), truth)
    assert results["cauchy"] < 1.5 * results["clean"] + 0.005, results  # the trajectory stays intact
    assert results["none"] > 3 * results["cauchy"], results  # without the kernel the false edge wrecks it


def test_g2o_file_is_written(tmp_path):
    b = _backend()
    _odometry_edges(b, _square_loop(6), np.random.default_rng(2))
    b.finalize()
    path = b.save(tmp_path / "kf.g2o")
    text = path.read_text()
    assert text.count("VERTEX_SE3:QUAT") == 6 and text.count("EDGE_SE3:QUAT") == 5


def test_voxel_map_memory_is_bounded_by_the_scene():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (20000, 3))
    col = rng.integers(0, 255, (20000, 3)).astype(np.uint8)
    m = VoxelMap(0.05)
    m.add(pts, col)
    n, nbytes = len(m), m.nbytes
    for _ in range(5):
        m.add(pts + rng.normal(0, 0.001, pts.shape), col)  # the same room seen again
    assert len(m) <= n * 1.05 and m.nbytes <= nbytes * 1.05
    assert n <= 21**3


LOOP = ["source.path=loop", "source.n_frames=80", "source.turns=1.15", "source.translation_m=0.5",
        "registration=null", "features.max_features=300"]


@pytest.fixture(scope="module")
def loop_run(tmp_path_factory):
    """A closed synthetic loop (1.15 turns), feature-only odometry so that it drifts measurably; tracking does
    not return to earlier keyframes by itself, so closing the loop is place recognition's job."""
    out = tmp_path_factory.mktemp("loop")
    summary = run_synthetic(out, [*LOOP, "mapping.revisit=false"])
    return out, summary


@pytest.mark.slow
def test_tracking_returns_to_the_first_keyframes_when_the_loop_comes_round(tmp_path, loop_run):
    run_synthetic(tmp_path, LOOP)
    stats = json.loads((tmp_path / "stats.json").read_text())
    back = [(f["index"], f["revisited"]) for f in stats["per_frame"] if "revisited" in f]
    assert back and stats["mapping"]["revisits"] == len(back)
    # the second pass over the start (frames 70-79 of 80 at 1.15 turns) is tracked against the first keyframes
    assert all(i >= 60 and kf <= 8 for i, kf in back), back
    without = json.loads((loop_run[0] / "stats.json").read_text())
    assert stats["mapping"]["keyframes"] < without["mapping"]["keyframes"]
    ate, ate_odo = stats["evaluation"]["ate"]["rmse_m"], stats["evaluation"]["ate_odometry"]["rmse_m"]
    assert ate < 0.85 * ate_odo, (ate, ate_odo)


def test_synthetic_loop_is_closed_and_improves_the_trajectory(loop_run):
    out, _summary = loop_run
    stats = json.loads((out / "stats.json").read_text())
    loops = [lp for lp in stats["mapping"]["loop_candidates"] if lp["accepted"]]
    assert loops, "no loop closure accepted"
    # every accepted loop really connects views of the same place (the start of the circle)
    assert all(lp["candidate"] <= 8 for lp in loops), loops
    ate, ate_odo = stats["evaluation"]["ate"]["rmse_m"], stats["evaluation"]["ate_odometry"]["rmse_m"]
    assert ate < 0.85 * ate_odo, (ate, ate_odo)


def test_run_folder_has_every_mapping_output(loop_run):
    out, _ = loop_run
    for name in ("trajectory.txt", "trajectory_odometry.txt", "keyframes.g2o", "map.ply", "stats.json", "config.yaml"):
        assert (out / name).exists(), name
    t, _ = read_tum(out / "trajectory.txt")
    t_odo, _ = read_tum(out / "trajectory_odometry.txt")
    assert len(t) == len(t_odo) == 80
    from plyfile import PlyData

    ply = PlyData.read(str(out / "map.ply"))
    v = ply["vertex"]
    assert len(v) > 1000 and {"x", "y", "z", "red", "green", "blue"} <= set(v.data.dtype.names)


def test_backend_none_keeps_the_raw_chain(tmp_path):
    summary = run_synthetic(tmp_path, ["backend.type=none"])
    _t, T = read_tum(tmp_path / "trajectory.txt")
    _t2, T2 = read_tum(tmp_path / "trajectory_odometry.txt")
    np.testing.assert_allclose(T, T2, atol=1e-6)
    assert summary.lost == 0


def test_floorplan_measures_the_room(loop_run):
    """The thesis's map accuracy on a scene whose size is known exactly: the room is 6 m x 5 m."""
    import cv2
    from plyfile import PlyData

    from slamkit.mapping.floorplan import FloorFrame

    out, _ = loop_run
    meta = json.loads((out / "floorplan.json").read_text())
    floor = FloorFrame(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["floor"].items()})
    assert floor.floor_seen and floor.support > 0.05
    v = PlyData.read(str(out / "map.ply"))["vertex"].data
    fp = floor.to_floor(np.stack([v["x"], v["y"], v["z"]], axis=1).astype(float))
    walls = fp[(fp[:, 2] > 0.3) & (fp[:, 2] < 2.0)]
    extent = sorted(np.percentile(walls[:, a], 99.8) - np.percentile(walls[:, a], 0.2) for a in (0, 1))
    assert extent[0] == pytest.approx(5.0, abs=0.1) and extent[1] == pytest.approx(6.0, abs=0.1), extent
    img = cv2.imread(str(out / "floorplan.png"))
    # the plan at the top, where floorplan.json's pixel mapping says; the legend below it
    assert img.shape[0] > meta["height_px"] and img.shape[1] >= meta["width_px"]
    plan = img[: meta["height_px"], : meta["width_px"]]
    colours = {tuple(c) for c in plan.reshape(-1, 3)[:: max(1, plan.size // 30000)]}
    assert {(255, 255, 255), (0, 0, 0), (205, 205, 205)} <= colours  # free, occupied, unknown
    # the same grid as a ROS map_server map: trinary values, the plan's cell size and origin
    grid = cv2.imread(str(out / "floorplan.pgm"), cv2.IMREAD_UNCHANGED)
    assert grid.shape == (meta["height_px"], meta["width_px"]) and set(np.unique(grid)) == {0, 205, 254}
    white, black = (plan == 255).all(axis=2), (plan == 0).all(axis=2)
    assert white[grid == 254].mean() > 0.9 and black[grid == 0].mean() > 0.9  # the path and scale bar drawn over
    ros = yaml.safe_load((out / "floorplan.yaml").read_text())
    assert ros["image"] == "floorplan.pgm" and ros["resolution"] == pytest.approx(meta["cell_m"])
    assert ros["origin"][:2] == pytest.approx(meta["origin_xy_m"], abs=1e-6) and ros["mode"] == "trinary"


def _plan_cells_in_world(out: Path) -> tuple[np.ndarray, np.ndarray]:
    """The floor plan's grid of a synthetic run and each cell's centre in the scene's world (x, y), placed by the
    run's own alignment to the ground truth."""
    import cv2

    from slamkit.mapping.floorplan import FloorFrame

    meta = json.loads((out / "floorplan.json").read_text())
    floor = FloorFrame(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["floor"].items()})
    grid = cv2.imread(str(out / "floorplan.pgm"), cv2.IMREAD_UNCHANGED)
    rows, cols = np.indices(grid.shape)
    x = meta["origin_xy_m"][0] + (cols.ravel() + 0.5) * meta["cell_m"]
    y = meta["origin_xy_m"][1] + (meta["height_px"] - 1 - rows.ravel() + 0.5) * meta["cell_m"]
    on_floor = np.asarray(floor.origin) + x[:, None] * np.asarray(floor.e1) + y[:, None] * np.asarray(floor.e2)
    T = np.array(json.loads((out / "stats.json").read_text())["evaluation"]["T_gt_est"])
    world = on_floor @ T[:3, :3].T + T[:3, 3]
    return grid.ravel(), world[:, :2]


def test_the_plan_is_free_where_the_cameras_looked_and_nowhere_past_the_walls(loop_run):
    """The synthetic room is [0, 6] x [0, 5] m with furniture along its walls: the free space is what the keyframes'
    depth passed over, which covers most of the room's floor (not only where the floor itself was seen) and stops
    at the walls; the obstacles are on the walls and the furniture."""
    from slamkit_plugins.sources.synthetic import Scene

    out, _ = loop_run
    grid, xy = _plan_cells_in_world(out)
    free, occupied = grid == 254, grid == 0
    inside = (xy[:, 0] > 0.15) & (xy[:, 0] < 5.85) & (xy[:, 1] > 0.15) & (xy[:, 1] < 4.85)
    beyond = (xy[:, 0] < -0.1) | (xy[:, 0] > 6.1) | (xy[:, 1] < -0.1) | (xy[:, 1] > 5.1)
    assert free[inside].mean() > 0.75, free[inside].mean()  # (the floor points alone cover about a third)
    assert free[beyond].sum() < 0.005 * free.sum()
    room = Scene.room(0)
    near = (xy[:, 0] < 0.1) | (xy[:, 0] > 5.9) | (xy[:, 1] < 0.1) | (xy[:, 1] > 4.9)
    for box in room.boxes:
        c, s = np.cos(box.yaw), np.sin(box.yaw)
        d = xy - np.asarray(box.center[:2])
        local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
        near |= (np.abs(local) <= np.asarray(box.half[:2]) + 0.1).all(axis=1)
    assert near[occupied].mean() > 0.95, near[occupied].mean()
    assert json.loads((out / "floorplan.json").read_text())["free_space"] == "depth rays of the keyframes"


def test_a_plan_without_a_floor_stands_on_the_largest_level_surface() -> None:
    """A desk seen from close by: its top and the things on it, no floor. The plan says what it stands on."""
    from slamkit.mapping.floorplan import find_floor, render_floorplan

    rng = np.random.default_rng(3)
    top = np.column_stack([rng.uniform(-0.6, 0.6, 4000), rng.uniform(0.3, 0.5, 4000) * 0 + 0.45,
                           rng.uniform(0.4, 1.4, 4000)])  # camera frame: y down, the desk 45 cm below the camera
    box = np.column_stack([rng.uniform(-0.1, 0.1, 800), rng.uniform(0.15, 0.4, 800), rng.uniform(0.8, 1.0, 800)])
    wall = np.column_stack([rng.uniform(-1, 1, 1500), rng.uniform(-0.5, 0.44, 1500), np.full(1500, 1.6)])
    cams = np.repeat(np.eye(4)[None], 5, axis=0)
    cams[:, 0, 3] = np.linspace(-0.2, 0.2, 5)
    floor = find_floor(np.concatenate([top, box, wall]), cams)
    assert not floor.floor_seen and floor.reference == "surface"
    assert np.dot(floor.up, [0, -1, 0]) > 0.999  # the desk's normal
    img, meta, grid = render_floorplan(np.concatenate([top, box, wall]), cams[:, :3, 3], floor, 0.02)
    assert meta["stands_on"].startswith("no floor seen") and (grid == 0).any() and (grid == 254).any()
    assert img.shape[0] > grid.shape[0] + 40  # the legend, and the line that says what the plan stands on
    walls_only = find_floor(wall, cams)
    assert walls_only.reference == "cameras" and not walls_only.floor_seen


def test_measure_command_prints_lengths_and_areas(loop_run, capsys):
    from slamkit.cli import main

    out, _ = loop_run
    assert main(["measure", str(out), "--length", "0,0,0", "3,4,0", "--area", "0,0", "50,0", "50,100", "0,100"]) == 0
    text = capsys.readouterr().out
    cell = json.loads((out / "floorplan.json").read_text())["cell_m"]
    assert "length: 5.0000 m" in text
    assert f"area: {50 * 100 * cell**2:.4f} m^2" in text
    # pixels of frame 0 lifted with its depth: distance independent of the pose, so compare to the lifted points
    assert main(["measure", str(out), "--pixels", "0", "40,120", "280,120"]) == 0
    assert "length:" in capsys.readouterr().out
    assert main(["measure", str(out), "--area", "1,1", "2,2"]) == 2
    assert "a polygon needs at least 3 corners" in capsys.readouterr().err
    assert main(["measure", str(out), "--length", "-1.5,0,0", "-.5,-3,0"]) == 0  # points left of and behind the origin
    assert "length: 3.1623 m" in capsys.readouterr().out


def test_accuracy_study_against_exact_synthetic_lengths(tmp_path, capsys):
    """Points picked by pixel in two different frames of the sample; the real distance between the surface
    points comes from the renderer's exact geometry and ground truth, the measured one from the run's noisy
    depth and estimated poses."""
    from pathlib import Path

    from slamkit_plugins.sources.synthetic import Renderer

    from slamkit.cli import main
    from slamkit.core.geometry import transform_points
    from slamkit.core.projection import lift_pixels

    sample = Path(__file__).parents[1] / "recordings" / "sample_room"
    run = tmp_path / "run"
    assert main(["run", str(sample), "-o", str(run), "-q"]) == 0
    src = resolve(["source.type=synthetic", "source.width=320", "source.height=240", "source.n_frames=20"]).build_source()
    renderer = Renderer(src.scene, src.camera)
    picks = [((0, (60.0, 80.0)), (12, (250.0, 150.0))), ((3, (160.0, 40.0)), (19, (100.0, 200.0))),
             ((5, (300.0, 120.0)), (5, (20.0, 120.0)))]
    recorded = {f.index: f for f in Session.open(sample).source().frames()}

    def valid_pixel(f, p):  # the nearest pixel with a depth reading (edges and dropouts have none)
        ok = np.argwhere(recorded[f].depth_m > 0)
        r, c = ok[np.argmin(np.sum((ok - [p[1], p[0]]) ** 2, axis=1))]
        return float(c), float(r)

    objects = []
    for k, ((fa, pa), (fb, pb)) in enumerate(picks):
        ends = []
        pa, pb = valid_pixel(fa, pa), valid_pixel(fb, pb)
        for f, p in ((fa, pa), (fb, pb)):
            depth = renderer.render(src.poses[f])[1]
            ends.append(transform_points(src.poses[f], lift_pixels(np.array([p], np.float32), depth, src.camera))[0])
        real = float(np.linalg.norm(ends[0] - ends[1]))
        objects.append({"name": f"pair {k}", "length_m": real, "a": {"frame": fa, "pixel": list(pa)},
                        "b": {"frame": fb, "pixel": list(pb)}})
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({"objects": objects}))
    assert main(["measure", str(run), "--study", str(study)]) == 0
    out = capsys.readouterr().out
    accuracies = [float(line.rsplit("accuracy ", 1)[1].split()[0]) for line in out.splitlines() if line.startswith("pair")]
    assert len(accuracies) == 3 and min(accuracies) > 97.0, out
    assert "overall: 3 objects, mean accuracy" in out


@pytest.mark.slow
def test_tracking_lost_then_relocalized_against_an_earlier_keyframe(tmp_path):
    """A covered lens for 13 frames while the camera turns 68 degrees: those frames are lost (no invented
    pose), and when the view returns to the start of the loop the tracker re-localizes on an early keyframe."""
    import cv2

    from slamkit.testing import make_tum_folder

    rec = make_tum_folder(tmp_path / "covered", ["source.path=loop", "source.n_frames=90", "source.turns=1.3",
                                                 "source.translation_m=0.5"])
    blank = set(range(62, 75))
    rgb = sorted((rec / "rgb").iterdir())
    depth = sorted((rec / "depth").iterdir())
    for i in blank:
        cv2.imwrite(str(rgb[i]), np.zeros((240, 320, 3), np.uint8))
        cv2.imwrite(str(depth[i]), np.zeros((240, 320), np.uint16))
    out = tmp_path / "run"
    from slamkit.cli import main

    assert main(["run", str(rec), "-o", str(out), "-q", "--set", "registration=null", "--set", "features.max_features=300"]) == 0
    stats = json.loads((out / "stats.json").read_text())
    assert set(stats["lost_frames"]) == blank
    back = [r for r in stats["per_frame"] if r.get("relocalized_to") is not None]
    assert back and back[0]["index"] == 75 and back[0]["relocalized_to"] <= 6, back[:1]
    t, _ = read_tum(out / "trajectory.txt")
    assert len(t) == 90 - len(blank)
    assert stats["evaluation"]["ate"]["rmse_m"] < 0.02


def _covered_loop(folder, frames, n_frames, turns):
    """The synthetic loop as a TUM folder, with the lens covered (black colour, no depth) over ``frames``."""
    import cv2

    from slamkit.testing import make_tum_folder

    rec = make_tum_folder(folder, ["source.path=loop", f"source.n_frames={n_frames}", f"source.turns={turns}",
                                   "source.translation_m=0.5"])
    rgb, depth = sorted((rec / "rgb").iterdir()), sorted((rec / "depth").iterdir())
    for i in frames:
        cv2.imwrite(str(rgb[i]), np.zeros((240, 320, 3), np.uint8))
        cv2.imwrite(str(depth[i]), np.zeros((240, 320), np.uint16))
    return rec


@pytest.mark.slow
def test_tracking_restarts_in_a_new_segment_that_a_loop_closure_joins_to_the_map(tmp_path, capsys):
    """The lens is covered for 20 frames while the camera turns 104 degrees, to views no keyframe has: the
    tracker starts a second segment there instead of staying lost, and when the loop comes round to the
    first views a verified loop closure joins it to the map."""
    from slamkit.cli import main

    blank = set(range(20, 40))
    rec = _covered_loop(tmp_path / "covered", blank, 90, 1.3)
    out = tmp_path / "run"
    assert main(["run", str(rec), "-o", str(out), "-q"]) == 0
    assert "every segment was joined to the map" in capsys.readouterr().out
    stats = json.loads((out / "stats.json").read_text())
    assert set(stats["lost_frames"]) == blank  # staying lost instead: frames 40-67 too
    start = stats["per_frame"][40]
    assert start["method"] == "new_segment" and start["segment"] == 1 and "restarted after 20 lost" in start["note"]
    segments = stats["mapping"]["segments"]
    assert [g["segment"] for g in segments] == [0, 1] and all(g["in_map"] for g in segments)
    assert stats["mapping"]["joins"][0]["segments"] == [0, 1]
    t, _ = read_tum(out / "trajectory.txt")
    assert len(t) == 70
    ev = stats["evaluation"]
    assert ev["ate"]["rmse_m"] < 0.02 < ev["ate_odometry"]["rmse_m"]  # the raw chain keeps the guessed placement


@pytest.mark.slow
def test_a_segment_that_nothing_joins_is_kept_out_of_the_map(tmp_path, capsys):
    """Never back to the first views: the two segments stay apart; the map is the one with more keyframes,
    and the other, placed only where tracking was lost, goes to a file of its own."""
    from slamkit.cli import main

    rec = _covered_loop(tmp_path / "covered", set(range(15, 35)), 60, 0.8)
    out = tmp_path / "run"
    assert main(["run", str(rec), "-o", str(out), "-q"]) == 0
    stats = json.loads((out / "stats.json").read_text())
    assert stats["lost"] == 20 and not stats["mapping"]["joins"]
    segments = stats["mapping"]["segments"]
    (main_seg,) = [g for g in segments if g["in_map"]]
    (apart,) = [g for g in segments if not g["in_map"]]
    assert main_seg["keyframes"] > apart["keyframes"]
    assert f"segments [{apart['segment']}] are not joined to the map" in capsys.readouterr().out
    assert (out / "map.ply").exists() and (out / f"map_segment{apart['segment']}.ply").exists()
    ev = stats["evaluation"]  # the whole trajectory includes the guessed placement; the map's frames alone do not
    assert ev["ate_in_map"]["rmse_m"] < 0.02 < ev["ate"]["rmse_m"]


@pytest.mark.slow
def test_with_icp_tracking_returns_to_the_first_keyframes_by_icp_alone(tmp_path):
    """Flow-followed frames carry no features: the return is found from the tracked pose and verified by ICP."""
    run_synthetic(tmp_path, LOOP[:4])  # the same loop, with the default GICP
    stats = json.loads((tmp_path / "stats.json").read_text())
    back = [f for f in stats["per_frame"] if "revisited" in f]
    assert back and all(f["index"] >= 60 and f["revisited"] <= 8 for f in back)
    assert all("n_keypoints" not in f for f in back)  # no feature extraction on those frames
    ate, ate_odo = stats["evaluation"]["ate"]["rmse_m"], stats["evaluation"]["ate_odometry"]["rmse_m"]
    assert ate < 0.85 * ate_odo, (ate, ate_odo)


def _palindrome(src, dst):
    """A TUM folder that plays ``src`` forward and then backward (stamps mirrored after the last frame, ground
    truth with them): the camera comes back along its own path, on real images."""
    dst.mkdir()
    for d in ("rgb", "depth"):
        (dst / d).symlink_to(src / d)
    lists = {n: [ln.split() for ln in (src / n).read_text().splitlines() if ln.strip() and not ln.startswith("#")]
             for n in ("rgb.txt", "depth.txt", "groundtruth.txt")}
    turn = max(float(lists[n][-1][0]) for n in ("rgb.txt", "depth.txt")) + 0.0167
    for name, rows in lists.items():
        rows = [r for r in rows if float(r[0]) < turn]
        back = [[f"{2 * turn - float(r[0]):.6f}", *r[1:]] for r in reversed(rows)]
        (dst / name).write_text("".join(" ".join(r) + "\n" for r in rows + back))


@pytest.mark.slow
def test_real_sequence_played_back_and_forth_reuses_its_keyframes(tmp_path):
    """On fr1_xyz played forward and then backward, the way back returns to the keyframes of the way out (no
    new keyframes, no frame lost) and the trajectory stays as accurate as the way out alone."""
    from conftest import real_sequence

    from slamkit.cli import main

    folder = tmp_path / "rgbd_dataset_freiburg1_xyz_palindrome"
    _palindrome(real_sequence("tum_fr1_xyz_head150"), folder)
    # played backward, the depth's rolling shutter runs against the motion, and its deskew would double it; and the
    # depth's latency too (its images are paired by their stamps)
    assert main(["run", str(folder), "-o", str(tmp_path / "run"), "-q", "--set", "pipeline.rolling_shutter=false",
                 "--set", "pipeline.depth_latency=given"]) == 0
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    frames = stats["per_frame"]
    half = len(frames) // 2
    assert all(r["status"] == "ok" for r in frames)
    assert sum(1 for r in frames[half:] if r.get("new_keyframe")) <= 1
    assert sum(1 for r in frames[half:] if "revisited" in r) >= 5
    assert stats["evaluation"]["ate"]["rmse_m"] < 0.02


@pytest.mark.slow
def test_real_sequence_with_a_covered_lens_relocalizes(tmp_path):
    """fr1_rpy with frames 60-79 black and without depth (a covered lens, 0.67 s while the camera turns): those
    frames are lost with their reason, and the first frame after is re-localized against an earlier keyframe
    (no new segment, no invented pose)."""
    import cv2
    from conftest import real_sequence

    from slamkit.cli import main

    src = real_sequence("tum_fr1_rpy_head150")
    folder = tmp_path / "rgbd_dataset_freiburg1_rpy_covered"
    for name, blank in (("rgb", np.zeros((480, 640, 3), np.uint8)), ("depth", np.zeros((480, 640), np.uint16))):
        (folder / name).mkdir(parents=True)
        rows = [ln for ln in (src / f"{name}.txt").read_text().splitlines() if ln.strip() and not ln.startswith("#")]
        for i, row in enumerate(rows):
            path = row.split()[1]
            if 60 <= i < 80:
                cv2.imwrite(str(folder / path), blank)
            else:
                (folder / path).symlink_to(src / path)
        (folder / f"{name}.txt").write_text("\n".join(rows) + "\n")
    (folder / "groundtruth.txt").symlink_to(src / "groundtruth.txt")
    # (paired by their stamps: the blank colour and depth images stay together, frames 60-79)
    assert main(["run", str(folder), "-o", str(tmp_path / "run"), "-q", "--set", "pipeline.depth_latency=given"]) == 0
    frames = json.loads((tmp_path / "run" / "stats.json").read_text())["per_frame"]
    lost = [r["index"] for r in frames if r["status"] == "lost"]
    assert lost == list(range(60, 80)) and all(frames[i]["reason"] == "no valid depth" for i in lost)
    assert "relocalized_to" in frames[80] and frames[80]["status"] == "ok"
    assert all(r.get("segment", 0) == 0 for r in frames)
    T = read_tum(tmp_path / "run" / "trajectory.txt")[0]
    assert len(T) == 130


@pytest.mark.slow
def test_released_keyframes_are_rebuilt_when_the_camera_returns(tmp_path):
    """With mapping.hot_keyframes=2 the first keyframes give back their registration structures long before the
    camera comes back to them; the returns rebuild them, and the trajectory is the same (to a micrometre)."""
    common = [*LOOP[:4], "mapping.background=false"]
    run_synthetic(tmp_path / "all", [*common, "mapping.hot_keyframes=null"])
    run_synthetic(tmp_path / "two", [*common, "mapping.hot_keyframes=2"])
    stats = json.loads((tmp_path / "two" / "stats.json").read_text())
    assert stats["mapping"]["released"] >= 5
    assert any("revisited" in f for f in stats["per_frame"])
    np.testing.assert_allclose(read_tum(tmp_path / "two" / "trajectory.txt")[1],
                               read_tum(tmp_path / "all" / "trajectory.txt")[1], rtol=0, atol=1e-6)
    assert json.loads((tmp_path / "all" / "stats.json").read_text())["mapping"]["released"] == 0


@pytest.mark.slow
def test_the_thumbnail_baseline_still_closes_the_loop(tmp_path):
    run_synthetic(tmp_path, [*LOOP, "mapping.revisit=false", "loop_closure.type=thumbnail"])
    stats = json.loads((tmp_path / "stats.json").read_text())
    loops = [lp for lp in stats["mapping"]["loop_candidates"] if lp["accepted"]]
    assert loops and all(lp["candidate"] <= 8 for lp in loops), loops


def test_a_vocabulary_built_from_a_recording_serves_the_bag_of_words(tmp_path, capsys):
    from slamkit.cli import main
    from slamkit.core.vocabulary import Vocabulary

    voc = tmp_path / "words.npz"
    assert main(["vocabulary", "build", "--words", "64", "--every", "2", "-o", str(voc)]) == 0
    assert "64 words over" in capsys.readouterr().out
    vocab = Vocabulary.load(voc)
    assert vocab.size == 64 and not vocab.binary and vocab.descriptor_size == 128 and vocab.meta["images"] == 10
    assert (vocab.idf >= 0).all() and vocab.idf.max() > 0  # a word in every image weighs nothing, a rare one more
    run = ["run", "-q", "--set", "loop_closure.type=bow", "--set", f"loop_closure.vocabulary={voc}"]
    assert main([*run, "-o", str(tmp_path / "a")]) == 0
    # a SIFT vocabulary with ORB features: found at the first keyframe, in the mapper, and said at once; the odometry
    # is kept and the run says what to do
    assert main([*run, "--set", "features.type=orb", "-o", str(tmp_path / "b")]) == 1
    said = capsys.readouterr()
    assert "slamkit: error: mapping keyframe 0 (frame 0): loop_closure.vocabulary" in said.err
    assert "it is for float descriptors of 128, the features give binary ones of 32" in said.err
    assert "Traceback" not in said.out + said.err and (tmp_path / "b" / "trajectory_odometry.txt").stat().st_size
    assert main(["run", "-q", "--set", "features.type=orb", "-o", str(tmp_path / "c")]) == 0  # the packaged ORB words


def _pitched_cameras(n: int, height_m: float, pitch_deg: float, rng: np.random.Generator) -> np.ndarray:
    """Hand-held cameras (world z up) at ``height_m``, looking down by ``pitch_deg`` in varied headings."""
    cams = np.repeat(np.eye(4)[None], n, axis=0)
    for k in range(n):
        yaw, pitch = rng.uniform(-0.4, 0.4), np.radians(pitch_deg + rng.uniform(-5, 5))
        forward = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        cams[k, :3, :3] = np.column_stack([right, np.cross(forward, right), forward])  # x right, y down, z forward
        cams[k, :3, 3] = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), height_m]
    return cams


def _box_surface(rng: np.random.Generator, lo: tuple[float, ...], hi: tuple[float, ...], n: int,
                 faces: tuple[int, ...] = (0, 1, 2)) -> np.ndarray:
    """``n`` points on the faces of an axis-aligned box across ``faces`` (axes: 2 is the top and bottom), with 3 mm
    noise."""
    p = rng.uniform(lo, hi, (n, 3))
    axis = rng.choice(np.array(faces), n)
    side = rng.integers(0, 2, n)
    p[np.arange(n), axis] = np.where(side, np.asarray(hi)[axis], np.asarray(lo)[axis])
    return p + rng.normal(0, 0.003, p.shape)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_floor_is_level_whatever_the_cameras_pitch(seed: int) -> None:
    """A camera pitched 40 degrees down at a desk in a room: its own up is 40 degrees off, the plan must not be.
    With the floor in view the plan stands on it; with only the desk and what is under it, on the desk, said."""
    from slamkit.mapping.floorplan import find_floor

    rng = np.random.default_rng(seed)
    cams = _pitched_cameras(30, 1.4, 40.0, rng)
    floor = np.column_stack([rng.uniform(-1, 3, 6000), rng.uniform(-2, 2, 6000), rng.normal(0, 0.004, 6000)])
    desk = np.column_stack([rng.uniform(1.0, 1.8, 4000), rng.uniform(-0.6, 0.6, 4000), rng.normal(0.75, 0.003, 4000)])
    under = _box_surface(rng, (1.05, -0.55, 0.0), (1.75, 0.55, 0.70), 3000, faces=(0, 1))  # legs, drawers
    clutter = _box_surface(rng, (1.2, -0.3, 0.75), (1.4, 0.0, 0.95), 600)
    wall = np.column_stack([np.full(3000, 2.5), rng.uniform(-2, 2, 3000), rng.uniform(0, 2.5, 3000)])
    ff = find_floor(np.concatenate([floor, desk, under, clutter, wall]), cams)
    assert ff.reference == "floor" and ff.floor_seen and abs(ff.origin[2]) < 0.02
    assert np.degrees(np.arccos(ff.up[2])) < 1.5 and ff.below_cameras_m == pytest.approx(1.4, abs=0.05)
    assert "stands on the floor" in ff.line()
    # close by: the desk fills the view, the floor under it is seen only at a slant (not a plane)
    slant = np.column_stack([rng.uniform(0.9, 1.9, 300), rng.uniform(-0.7, 0.7, 300), rng.uniform(0, 0.3, 300)])
    near = find_floor(np.concatenate([desk, under, clutter, slant]), cams)
    assert near.reference == "surface" and not near.floor_seen
    assert np.degrees(np.arccos(near.up[2])) < 1.5 and near.origin[2] == pytest.approx(0.75, abs=0.02)
    assert "no floor seen" in near.line()


@pytest.mark.slow
@pytest.mark.parametrize(("name", "sets"), [("tum_fr1_xyz_head150", ["registration.type=irls"]),
                                            ("tum_fr1_rpy_head150", ["pipeline.depth_latency=given"])])
def test_the_plan_of_a_real_desk_is_level_and_says_what_it_stands_on(tmp_path, name, sets) -> None:
    """The camera looks down at a desk (its own up 40 degrees off): the plan stands on a surface within 3 degrees of
    the motion capture's vertical, and the console says which and how sure."""
    from conftest import real_sequence

    import slamkit
    from slamkit.core.evaluation import pose_alignment

    folder = real_sequence(name)
    said: list[str] = []
    slamkit.Session.open(folder, overrides=sets).run(tmp_path / "r", log=said.append)
    up = np.array(json.loads((tmp_path / "r" / "floorplan.json").read_text())["floor"]["up"])
    source = Session.open(folder).source()
    gt = source.ground_truth() or []
    source.close()
    t, T = read_tum(tmp_path / "r" / "trajectory.txt")
    G = pose_alignment(t, T, np.array([p.timestamp for p in gt]), np.array([p.T_world_cam for p in gt]))
    assert np.degrees(np.arccos(abs((G[:3, :3] @ up)[2]))) < 3.0
    line = next(s for s in said if s.startswith("floor plan: stands on "))
    assert "% of the map's points" in line and "m below the cameras" in line
