"""Five-finger hand (DLR-HIT II-like) generated as URDF and merged onto a KUKA iiwa arm.

The hand: a palm box plus five fingers of three phalanges each (15 revolute flexion joints;
the DLR-HIT II has 4 joints per finger with the last two coupled, i.e. 3 DOF per finger).
Four fingers sit in a row on the palm's +y edge, the thumb opposes them on the -y edge.
All fingers flex towards the palm's front (+z of the palm frame).  The tool-centre point
(``<side>_hand_tcp``) is the centre of the palm's front face; ``hand_pose`` is its pose.

Light phalanges chatter under explicit joint damping, so every phalanx carries a rotational
inertia floor (``ARMATURE``) standing in for the reflected rotor inertia of the finger drive;
the scene loads the URDF with ``URDF_USE_INERTIA_FROM_FILE`` so that it is used.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

FINGERS = ('thumb', 'index', 'middle', 'ring', 'little')
SIDES = ('left', 'right')
ARM_JOINTS = tuple(f'iiwa_joint_{i}' for i in range(1, 8))

# geometry (m) and masses (kg)
PALM_SIZE = (0.08, 0.10, 0.03)          # x (across the fingers), y (finger direction), z (thickness)
FLANGE_OFFSET = 0.045                   # palm base from the iiwa link-7 frame along its z
PHALANX_LENGTHS = (0.05, 0.035, 0.03)
PHALANX_WIDTH = 0.018
PHALANX_MASSES = (0.04, 0.03, 0.02)
PALM_MASS = 0.45
ARMATURE = 2e-4                          # kg m^2, inertia floor per phalanx (rotor inertia)
FINGER_X = {'index': 0.03, 'middle': 0.01, 'ring': -0.01, 'little': -0.03, 'thumb': 0.0}
FINGER_LIMITS = (-0.3, 2.0)              # flexion range of every finger joint (rad); 0 = straight

# eigengrasp (finger synergy) of the top grasp of the pepper-mill cap: relative flexion
# of joints 1, 2, 3 of each finger, normalised to unit norm over the 15 joints of a hand
SYNERGY_PROFILE = {
    'thumb': (1.0, 0.55, 0.45),
    'index': (1.0, 0.55, 0.45),
    'middle': (1.0, 0.55, 0.45),
    'ring': (1.0, 0.55, 0.45),
    'little': (1.0, 0.55, 0.45),
}


def finger_joint_names(side: str) -> list[str]:
    return [f'{side}_{f}_joint_{j}' for f in FINGERS for j in (1, 2, 3)]


def arm_joint_names(side: str) -> list[str]:
    return [f'{side}_{j}' for j in ARM_JOINTS]


def all_joint_names() -> list[str]:
    """The 44 joints in the order of ``joint_states``: left arm, left fingers, right arm, right fingers."""
    names = []
    for side in SIDES:
        names += arm_joint_names(side) + finger_joint_names(side)
    return names


def eigengrasp(side: str = 'right') -> dict[str, float]:
    """Unit-norm synergy weights over the 15 finger joints of one hand."""
    w = np.array([SYNERGY_PROFILE[f][j] for f in FINGERS for j in range(3)], dtype=float)
    w /= np.linalg.norm(w)
    return {n: float(round(x, 6)) for n, x in zip(finger_joint_names(side), w)}


def eigengrasp_vector(side: str = 'right') -> np.ndarray:
    w = np.array(list(eigengrasp(side).values()))
    return w / np.linalg.norm(w)


def _box_inertia(m, sx, sy, sz, floor=0.0):
    return (max(m * (sy * sy + sz * sz) / 12, floor), max(m * (sx * sx + sz * sz) / 12, floor),
            max(m * (sx * sx + sy * sy) / 12, floor))


def _link(name, mass, inertia, origin=(0, 0, 0), box=None, color='0.8 0.8 0.8 1', lateral=None):
    ixx, iyy, izz = inertia
    o = ' '.join(f'{v:.6g}' for v in origin)
    geom = ''
    if box is not None:
        size = ' '.join(f'{v:.6g}' for v in box)
        geom = (f'<visual><origin xyz="{o}"/><geometry><box size="{size}"/></geometry>'
                f'<material name="{name}_mat"><color rgba="{color}"/></material></visual>'
                f'<collision><origin xyz="{o}"/><geometry><box size="{size}"/></geometry></collision>')
    contact = f'<contact><lateral_friction value="{lateral}"/></contact>' if lateral else ''
    return (f'<link name="{name}">{contact}<inertial><origin xyz="{o}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>'
            f'</inertial>{geom}</link>\n')


def _joint(name, jtype, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(1, 0, 0),
           limits=None):
    s = (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
         f'<origin xyz="{" ".join(f"{v:.6g}" for v in xyz)}" rpy="{" ".join(f"{v:.6g}" for v in rpy)}"/>')
    if jtype == 'revolute':
        lo, hi = limits
        s += (f'<axis xyz="{" ".join(str(v) for v in axis)}"/>'
              f'<limit lower="{lo}" upper="{hi}" effort="5" velocity="10"/>'
              f'<dynamics damping="0" friction="0"/>')
    return s + '</joint>\n'


def hand_urdf_fragment(side: str, parent: str) -> str:
    """Links and joints of one hand, attached to ``parent`` (the arm's link 7)."""
    px, py, pz = PALM_SIZE
    out = [_link(f'{side}_palm', PALM_MASS, _box_inertia(PALM_MASS, px, py, pz),
                 origin=(0, 0, pz / 2), box=PALM_SIZE, color='0.3 0.3 0.35 1'),
           _joint(f'{side}_palm_joint', 'fixed', parent, f'{side}_palm',
                  xyz=(0, 0, FLANGE_OFFSET)),
           _link(f'{side}_hand_tcp', 0.001, (1e-6, 1e-6, 1e-6)),
           _joint(f'{side}_hand_tcp_joint', 'fixed', f'{side}_palm', f'{side}_hand_tcp',
                  xyz=(0, 0, pz))]
    w = PHALANX_WIDTH
    for finger in FINGERS:
        if finger == 'thumb':
            base_xyz, base_rpy = (FINGER_X[finger], -py / 2, pz / 2), (0, 0, math.pi)
        else:
            base_xyz, base_rpy = (FINGER_X[finger], py / 2, pz / 2), (0, 0, 0)
        parent_link = f'{side}_palm'
        for j, (length, mass) in enumerate(zip(PHALANX_LENGTHS, PHALANX_MASSES), start=1):
            link = f'{side}_{finger}_link_{j}'
            # the armature floor is about the joint axis (x); keep the other axes physical
            # (isotropic, so the inertia tensor stays physical: ixx <= iyy + izz)
            inertia = _box_inertia(mass, w, length, w, floor=ARMATURE)
            out.append(_link(link, mass, inertia, origin=(0, length / 2, 0),
                             box=(w, length, w), color='0.75 0.72 0.68 1', lateral=1.0))
            xyz, rpy = (base_xyz, base_rpy) if j == 1 else ((0, PHALANX_LENGTHS[j - 2], 0), (0, 0, 0))
            out.append(_joint(f'{side}_{finger}_joint_{j}', 'revolute', parent_link, link,
                              xyz=xyz, rpy=rpy, axis=(1, 0, 0), limits=FINGER_LIMITS))
            parent_link = link
    return ''.join(out)


def arm_with_hand_urdf(side: str, pybullet_data_path: str) -> str:
    """The iiwa URDF with prefixed names, absolute mesh paths and the hand on link 7."""
    src = Path(pybullet_data_path, 'kuka_iiwa', 'model.urdf').read_text()
    mesh_dir = Path(pybullet_data_path, 'kuka_iiwa').as_posix()
    src = re.sub(r'filename="(meshes/[^"]+)"', lambda m: f'filename="{mesh_dir}/{m.group(1)}"', src)
    src = src.replace('lbr_iiwa_joint_', f'{side}_iiwa_joint_')
    src = src.replace('lbr_iiwa_link_', f'{side}_iiwa_link_')
    src = re.sub(r'<robot name="[^"]*"', f'<robot name="{side}_iiwa_hand"', src)
    # arm damping is done by the impedance controller
    src = src.replace('<dynamics damping="0.5"/>', '<dynamics damping="0.0"/>')
    frag = hand_urdf_fragment(side, f'{side}_iiwa_link_7')
    idx = src.rindex('</robot>')
    return src[:idx] + frag + src[idx:]


def write_arm_urdfs(cache_dir: str | os.PathLike, pybullet_data_path: str) -> dict[str, str]:
    """Write ``<side>_iiwa_hand.urdf`` for both sides; returns their paths.

    pybullet caches URDFs by path within a physics client, so the content is keyed into the
    file name (a changed hand model never reuses a stale cached file)."""
    import hashlib
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for side in SIDES:
        text = arm_with_hand_urdf(side, pybullet_data_path)
        digest = hashlib.sha1(text.encode()).hexdigest()[:10]
        path = cache_dir / f'{side}_iiwa_hand_{digest}.urdf'
        if not path.exists():
            tmp = path.with_suffix(f'.tmp{os.getpid()}')
            tmp.write_text(text)
            os.replace(tmp, path)
        paths[side] = str(path)
    return paths
