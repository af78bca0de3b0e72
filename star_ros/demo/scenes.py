"""Pictures of the simulated scenes, like the paper's Figs. 1, 3 and 5, rendered headless with
pybullet's TinyRenderer (software rasterizer: no display, no OpenGL)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p

WIDTH, HEIGHT = 480, 360


def render(cid: int, target, distance: float, yaw: float, pitch: float) -> np.ndarray:
    view = p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw, pitch, 0.0, 2,
                                               physicsClientId=cid)
    proj = p.computeProjectionMatrixFOV(50.0, WIDTH / HEIGHT, 0.05, 5.0, physicsClientId=cid)
    _, _, rgba, _, _ = p.getCameraImage(WIDTH, HEIGHT, view, proj, renderer=p.ER_TINY_RENDERER,
                                        physicsClientId=cid)
    return np.reshape(np.asarray(rgba, dtype=np.uint8), (HEIGHT, WIDTH, 4))[:, :, :3]


def _save(image: np.ndarray, path: Path) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    plt.imsave(path, image)
    return path


def push_images(out: Path, seed: int = 0) -> list[Path]:
    """The pushing scene at the first state (hand free) and once the hand pushes the box."""
    from star_ros.sim.dataset import episode_rng, get_task
    task = get_task('push')
    task.reset(episode_rng(seed, 0))
    cid = task.scene.cid
    box = np.array(task.marker_pose()[0])
    paths = [_save(render(cid, box - [0.15, 0, 0.05], 1.1, 60.0, -25.0), out / 'scene_push_free.png')]
    for _ in range(14):
        task.apply((0.01, 0.0))
    box = np.array(task.marker_pose()[0])
    paths.append(_save(render(cid, box - [0.15, 0, 0.05], 1.1, 60.0, -25.0),
                       out / 'scene_push_contact.png'))
    return paths


def mill_image(out: Path, seed: int = 0) -> Path:
    """The pepper mill held by the left hand, the right hand's fingers closed on the cap."""
    from star_ros.sim.dataset import episode_rng, get_task
    task = get_task('mill')
    task.reset(episode_rng(seed, 0))
    for _ in range(12):
        task.apply((0.25, 0.0))
    target = np.array(task.marker_pose()[0]) - [0, 0, 0.08]
    return _save(render(task.scene.cid, target, 0.75, 40.0, -20.0), out / 'scene_mill_grasp.png')


def render_all(out: Path) -> list[Path]:
    return push_images(Path(out)) + [mill_image(Path(out))]
