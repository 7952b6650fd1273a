"""Videos of closed-loop runs: the arm drawn by MuJoCo's offscreen renderer (EGL; OSMesa with
MUJOCO_GL=osmesa), a marker where the goal puts the tip, and a caption with the method, the time
and the error; written as an animated GIF through Pillow (matplotlib's own dependency, so no
encoder to install).

The arm is drawn by its URDF's visual meshes where MuJoCo reads them (STL, OBJ), and the links
whose meshes are Collada (which MuJoCo does not read) as capsules from each link's joint to the
next (and to the tip).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import click

from linmpc.codegen.methods import method_names
from linmpc.codegen.robot import Robot

from .cli_types import POSITIVE, ROBOT, parse_methods, progress
from .mujoco_plant import mujoco_urdf
from .studies.steps import plant_option

FPS = 25
SIZE = (480, 360)               # px, width x height
# sizes as fractions of the arm's length
LINK_RADIUS, TIP_RADIUS, GOAL_RADIUS, PAYLOAD_HALF_SIDE = 0.02, 0.03, 0.035, 0.03
TIP_COLOR, GOAL_COLOR, LINK_COLOR = (0.9, 0.4, 0.1, 1.0), (0.1, 0.7, 0.2, 0.6), (0.3, 0.45, 0.7, 1.0)
PAYLOAD_COLOR = (0.5, 0.3, 0.2, 1.0)


class VideoError(RuntimeError):
    """The video cannot be rendered here; the message says why and what to set."""


# MuJoCo picks its OpenGL platform when it is first imported (by the plant, say): offscreen EGL
# unless the user chose one.
os.environ.setdefault("MUJOCO_GL", "egl")


def _mujoco():
    import mujoco
    return mujoco


def _subtree(body, depth=0, distance=0.0):
    """(depth, body, distance along the chain from ``body``, m) of ``body`` and every body below."""
    yield depth, body, distance
    for child in body.bodies:
        yield from _subtree(child, depth + 1, distance + float(np.linalg.norm(child.pos)))


def drawing_model(robot: Robot, payload_com=None):
    """(model, the tip's geom name) of the arm, from the first free joint's link out (the rest of
    the robot left out): each link by its URDF visual meshes where MuJoCo reads them (STL, OBJ),
    else as capsules from its origin to its children's; a sphere at the deepest link past the
    last free joint (the tip); with ``payload_com`` (m, the last joint's frame) a box "payload"
    there. Sizes are fractions of the arm's length (along its links to the tip)."""
    mujoco = _mujoco()
    spec = mujoco.MjSpec.from_string(mujoco_urdf(robot, "visual")[0])
    entries = list(_subtree(spec.joints[0].parent))
    arm = [body for _, body, _ in entries]
    along = {body.name: distance for _, body, distance in entries}
    for body in spec.bodies:
        if body.name not in along:
            for geom in list(body.geoms):
                spec.delete(geom)
    _, tip, _ = max(_subtree(spec.joints[-1].parent), key=lambda entry: entry[0])
    scale = max(along[tip.name], 0.2)         # m, the arm's length to its tip
    drawing = dict(contype=0, conaffinity=0)
    for body in arm:
        if any(geom.type == mujoco.mjtGeom.mjGEOM_MESH for geom in body.geoms):
            continue                           # drawn by its own mesh
        for end in (np.array(child.pos) for child in body.bodies):
            if np.linalg.norm(end) > 1e-6:
                body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[LINK_RADIUS * scale, 0, 0],
                              fromto=[0, 0, 0, *end], rgba=list(LINK_COLOR), **drawing)
    tip.add_geom(name="tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[TIP_RADIUS * scale, 0, 0],
                 rgba=list(TIP_COLOR), **drawing)
    if payload_com is not None:
        spec.joints[-1].parent.add_geom(name="payload", type=mujoco.mjtGeom.mjGEOM_BOX,
                                        size=[PAYLOAD_HALF_SIDE * scale] * 3, pos=list(payload_com),
                                        rgba=list(PAYLOAD_COLOR), **drawing)
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.95, 0.95, 0.97],
                     rgb2=[0.75, 0.78, 0.82], width=64, height=64)
    world = spec.worldbody
    world.add_light(pos=[0, 0, 4], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    goal = world.add_body(name="goal", mocap=True)
    goal.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[GOAL_RADIUS * scale, 0, 0],
                  rgba=list(GOAL_COLOR), **drawing)
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return spec.compile(), "tip"


def frames(robot: Robot, t, q, goals, label: str, size=SIZE, fps: int = FPS,
           payload: tuple[np.ndarray, float] | None = None) -> list[np.ndarray]:
    """The motion q(t) (rad, one row per sample) as RGB frames (height x width x 3), ``fps`` a
    second of simulated time; ``goals`` one goal for the whole motion or one per sample (the
    marker moves with it). ``payload`` (centre of mass in the last joint's frame, m; time of the
    pick-up, s) draws the payload carried from then on."""
    from PIL import Image, ImageDraw
    mujoco = _mujoco()
    t, q = np.asarray(t, dtype=float), np.asarray(q, dtype=float)
    goals = np.broadcast_to(np.asarray(goals, dtype=float), q.shape)
    model, tip = drawing_model(robot, None if payload is None else payload[0])
    data = mujoco.MjData(model)
    tip_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, tip)
    payload_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "payload")

    goal_tips, points = {}, []          # where each goal puts the tip; every geom there
    for goal in np.unique(goals, axis=0):
        data.qpos[:] = goal
        mujoco.mj_forward(model, data)
        goal_tips[tuple(goal)] = data.geom_xpos[tip_id].copy()
        points.append(data.geom_xpos.copy())
    points = np.concatenate(points)
    camera = mujoco.MjvCamera()
    camera.lookat[:] = 0.5 * (points.min(axis=0) + points.max(axis=0))
    camera.distance = 2.2 * max(float(np.max(np.ptp(points, axis=0))), 0.3)
    camera.azimuth, camera.elevation = 135.0, -20.0
    try:
        renderer = mujoco.Renderer(model, size[1], size[0])
    except Exception as err:        # no EGL or OSMesa: said with what to set
        raise VideoError(f"MuJoCo cannot render offscreen here (MUJOCO_GL="
                         f"{os.environ.get('MUJOCO_GL')}: {err}); try MUJOCO_GL=osmesa with "
                         "libosmesa installed") from None
    images = []
    try:
        for now in np.arange(0.0, t[-1] + 1e-9, 1.0 / fps):
            k = min(int(np.searchsorted(t, now - 1e-12)), len(t) - 1)
            data.mocap_pos[0] = goal_tips[tuple(goals[k])]
            if payload is not None:
                model.geom_rgba[payload_id, 3] = PAYLOAD_COLOR[3] if t[k] >= payload[1] else 0.0
            data.qpos[:] = q[k]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera)
            image = Image.fromarray(renderer.render())
            error = float(np.max(np.abs(np.rad2deg(q[k] - goals[k]))))
            draw = ImageDraw.Draw(image)
            draw.rectangle((0, 0, size[0], 22), fill=(255, 255, 255))
            draw.text((8, 5), f"{label}   t = {t[k]:.2f} s   largest joint error {error:.2f} deg"
                      "   (green: the goal)", fill=(0, 0, 0))
            images.append(np.asarray(image))
    finally:
        renderer.close()
    return images


def write_gif(images: list[np.ndarray], path: Path, fps: int = FPS) -> Path:
    """The frames as an animated GIF, looping; written beside the target and renamed into place."""
    from PIL import Image
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise VideoError(f"{path}: videos are written as GIF (Pillow's encoder); name it .gif")
    pictures = [Image.fromarray(image) for image in images]
    partial = path.with_name(f".{path.name}.partial")
    pictures[0].save(partial, format="GIF", save_all=True, append_images=pictures[1:],
                     duration=round(1000 / fps), loop=0)
    partial.replace(path)
    return path


@click.command("sim")
@click.argument("robot", type=ROBOT)
@click.option("--method", default="ct", show_default=True,
              callback=lambda ctx, param, value: parse_methods(value, method_names())[0] if value else value,
              help="The method whose generated C controller runs.")
@click.option("--test", "test_index", type=click.IntRange(min=1), default=1, show_default=True,
              help="Which of the robot file's step tests.")
@click.option("--duration", type=POSITIVE, default=None,
              help="Simulated time, s  [default: the robot file's step-test duration]")
@click.option("--video", "video_file", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The animated GIF to write.")
@plant_option
def sim_command(robot, method, plant, test_index, duration, video_file):
    """One step test in closed loop, rendered: the arm, its goal and a caption, as a GIF."""
    import time
    from .studies.steps import check_methods_available, run_steps, step_tests
    from .studies.style import METHOD_LABELS
    check_methods_available(robot, [method])
    if video_file.suffix.lower() != ".gif":
        raise click.BadParameter(f"{video_file}: videos are written as GIF (Pillow's encoder); "
                                 "name it .gif", param_hint="--video")
    tests = step_tests(robot)
    if test_index > len(tests):
        raise click.BadParameter(f"{robot.name} has {len(tests)} step tests", param_hint="--test")
    test = tests[test_index - 1]
    start = time.perf_counter()
    try:
        run = run_steps(robot, [method], [test], duration, plant=plant)[method][0]
        images = frames(robot, run.t, run.q, run.q_goal,
                        f"{robot.name} {METHOD_LABELS.get(method, method)} ({plant.label})")
        write_gif(images, video_file)
    except VideoError as err:
        raise click.ClickException(str(err)) from None
    progress(f"wrote {video_file}: {len(images)} frames of {SIZE[0]}x{SIZE[1]} px, "
             f"{run.t[-1]:.2f} s of {test.note} ({time.perf_counter() - start:.1f} s)")
