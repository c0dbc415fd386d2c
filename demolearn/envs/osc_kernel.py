"""The compiled part of `envs.fast_step`: robosuite's control substeps as numba functions
calling MuJoCo's C API.

`substeps` runs `mj_step1`, per arm `arm_state` (robosuite's `Controller.update`) and
`arm_torques` (`OperationalSpaceController.run_controller`, the same operations in the same
order, robosuite's own compiled `orientation_error` / `nullspace_torques`), then `mj_step2`.
Where its arithmetic differs from robosuite's (`lambdas`, `mm` / `mv`), only rounding changes.
"""

from __future__ import annotations

import os
from typing import Any

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types
from robosuite.utils.control_utils import nullspace_torques, orientation_error


def _mujoco_library() -> str:
    import mujoco

    folder = os.path.dirname(mujoco.__file__)
    names = [n for n in os.listdir(folder) if n.startswith("libmujoco.so")]
    if not names:
        raise RuntimeError(f"no libmujoco.so in {folder}")
    return os.path.join(folder, max(names))


# MuJoCo's C functions, resolved by name when numba links (so that the compiled loop can be
# cached on disk): the library the Python bindings loaded, made visible to numba's linker.
llvm.load_library_permanently(_mujoco_library())
_vp = types.uintp  # pointers, passed as addresses (the same in the x86-64 / aarch64 C ABI)
mj_step1: Any = types.ExternalFunction("mj_step1", types.void(_vp, _vp))
mj_step2: Any = types.ExternalFunction("mj_step2", types.void(_vp, _vp))
mj_full_m: Any = types.ExternalFunction("mj_fullM", types.void(_vp, _vp, _vp))
mj_jac_site: Any = types.ExternalFunction("mj_jacSite", types.void(_vp, _vp, _vp, _vp, types.int32))


@numba.njit(cache=True)
def spd_inverse(a: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """The inverse of a symmetric positive-definite `a` by Cholesky (a = L L^T), or an
    empty array where `a` is not positive definite."""
    n = a.shape[0]
    lo = np.zeros((n, n))
    for j in range(n):
        s = a[j, j]
        for p in range(j):
            s -= lo[j, p] * lo[j, p]
        if not s > 0.0:
            return np.empty((0, 0))
        lo[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = a[i, j]
            for p in range(j):
                s -= lo[i, p] * lo[j, p]
            lo[i, j] = s / lo[j, j]
    li = np.zeros((n, n))  # L^-1, lower triangular
    for j in range(n):
        li[j, j] = 1.0 / lo[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for p in range(j, i):
                s -= lo[i, p] * li[p, j]
            li[i, j] = s / lo[i, i]
    inv = np.empty((n, n))  # a^-1 = L^-T L^-1
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for p in range(i, n):
                s += li[p, i] * li[p, j]
            inv[i, j] = s
            inv[j, i] = s
    return inv


@numba.njit(cache=True)
def inverse(a: np.ndarray, pseudo: bool) -> np.ndarray:  # pragma: no cover - compiled
    """`np.linalg.inv(a)` (`pseudo` False) or `np.linalg.pinv(a)` (True) of a symmetric
    positive-definite `a`, by Cholesky; where `a` is not positive definite or is near
    singular (1-norm condition estimate above 1e10) robosuite's own LAPACK call. Below that
    bound the two agree to cond x eps."""
    inv = spd_inverse(a)
    if inv.shape[0] == a.shape[0]:
        cond = np.abs(a).sum(axis=0).max() * np.abs(inv).sum(axis=0).max()
        if cond < 1e10:
            return inv
    return np.ascontiguousarray(np.linalg.pinv(a) if pseudo else np.linalg.inv(a))


@numba.njit(cache=True)
def mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """a @ b in plain loops (BLAS call overhead dominates at these sizes)."""
    n, k = a.shape
    out = np.zeros((n, b.shape[1]))
    for i in range(n):
        for p in range(k):
            x = a[i, p]
            for j in range(b.shape[1]):
                out[i, j] += x * b[p, j]
    return out


@numba.njit(cache=True)
def mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """a @ v in plain loops."""
    out = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        acc = 0.0
        for p in range(a.shape[1]):
            acc += a[i, p] * v[p]
        out[i] = acc
    return out


@numba.njit(cache=True)
def lambdas(
    mass_matrix: np.ndarray, j_full: np.ndarray, j_pos: np.ndarray, j_ori: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """robosuite's `opspace_matrices`, its pseudo-inverses of the (positive-definite)
    operational-space inertias taken as inverses where well conditioned (`inverse`)."""
    mass_matrix_inv = inverse(mass_matrix, False)
    lambda_full_inv = mm(mm(j_full, mass_matrix_inv), j_full.T.copy())
    lambda_pos_inv = mm(mm(j_pos, mass_matrix_inv), j_pos.T.copy())
    lambda_ori_inv = mm(mm(j_ori, mass_matrix_inv), j_ori.T.copy())
    lambda_full = inverse(lambda_full_inv, True)
    lambda_pos = inverse(lambda_pos_inv, True)
    lambda_ori = inverse(lambda_ori_inv, True)
    jbar = mm(mm(mass_matrix_inv, j_full.T.copy()), lambda_full)
    nullspace_matrix = np.eye(j_full.shape[-1], j_full.shape[-1]) - mm(jbar, j_full)
    return lambda_full, lambda_pos, lambda_ori, nullspace_matrix


@numba.njit(cache=True)
def arm_state(
    m: int,
    d: int,
    k: int,
    qpos: np.ndarray,
    qvel: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    full_m: np.ndarray,
    arms_int: np.ndarray,
    qvel_idx: np.ndarray,
    qpos_idx: np.ndarray,
    jacp: np.ndarray,
    jacr: np.ndarray,
    out_ref: np.ndarray,
    out_ori: np.ndarray,
    out_jfull: np.ndarray,
    out_mass: np.ndarray,
    out_joint: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Arm k's `CompositeController.update_state` and `Controller.update` (lite physics: no
    forward) into the `out_*` rows: origin, reference pose and velocity, Jacobian, joint state,
    mass matrix (`full_m`, this substep's)."""
    eef = arms_int[k, 0]
    base = arms_int[k, 1]
    nj = arms_int[k, 4]
    qv = qvel_idx[k, :nj]
    out_ref[k, 3] = site_xpos[base]
    out_ori[k, 1] = site_xmat[base].reshape((3, 3))
    out_ref[k, 0] = site_xpos[eef]
    out_ori[k, 0] = site_xmat[eef].reshape((3, 3))
    mj_jac_site(m, d, jacp.ctypes.data, jacr.ctypes.data, eef)
    out_ref[k, 1] = mv(jacp, qvel)
    out_ref[k, 2] = mv(jacr, qvel)
    for c in range(nj):
        for r in range(3):
            out_jfull[k, r, c] = jacp[r, qv[c]]
            out_jfull[k, 3 + r, c] = jacr[r, qv[c]]
        out_joint[k, 0, c] = qpos[qpos_idx[k, c]]
        out_joint[k, 1, c] = qvel[qv[c]]
        for r in range(nj):
            out_mass[k, r, c] = full_m[qv[r], qv[c]]


@numba.njit(cache=True)
def arm_torques(
    m: int,
    d: int,
    k: int,
    qvel: np.ndarray,
    qfrc_bias: np.ndarray,
    ctrl: np.ndarray,
    arms_int: np.ndarray,
    qvel_idx: np.ndarray,
    act_idx: np.ndarray,
    act_low: np.ndarray,
    act_high: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    goal_pos: np.ndarray,
    goal_ori: np.ndarray,
    initial_joint: np.ndarray,
    base_jacp: np.ndarray,
    base_jacr: np.ndarray,
    out_ref: np.ndarray,
    out_ori: np.ndarray,
    out_jfull: np.ndarray,
    out_mass: np.ndarray,
    out_joint: np.ndarray,
    out_torques: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Arm k's `OperationalSpaceController.run_controller` (no interpolators) on the state
    `arm_state` left, then `FixedBaseRobot.control`'s clip into the actuator range and `ctrl`."""
    base = arms_int[k, 1]
    nj = arms_int[k, 4]
    qv = qvel_idx[k, :nj]
    ref_pos, ref_pos_vel, ref_ori_vel, origin_pos = out_ref[k, 0], out_ref[k, 1], out_ref[k, 2], out_ref[k, 3]
    ref_ori, origin_ori = out_ori[k, 0], out_ori[k, 1]
    j_full = out_jfull[k, :, :nj].copy()
    j_pos = j_full[:3].copy()
    j_ori = j_full[3:].copy()
    mass = out_mass[k, :nj, :nj].copy()
    joint_pos = out_joint[k, 0, :nj].copy()
    joint_vel = out_joint[k, 1, :nj].copy()
    if arms_int[k, 3] == 1:
        desired_world_pos = origin_pos + mv(origin_ori, goal_pos[k])
        desired_world_ori = mm(origin_ori, goal_ori[k])
    else:
        desired_world_pos = goal_pos[k].copy()
        desired_world_ori = goal_ori[k].copy()
    ori_error = orientation_error(desired_world_ori, ref_ori)
    position_error = desired_world_pos - ref_pos
    mj_jac_site(m, d, base_jacp.ctypes.data, base_jacr.ctypes.data, base)
    vel_pos_error = -(ref_pos_vel - mv(base_jacp, qvel))
    desired_force = np.multiply(position_error, kp[k, 0:3]) + np.multiply(vel_pos_error, kd[k, 0:3])
    vel_ori_error = -(ref_ori_vel - mv(base_jacr, qvel))
    desired_torque = np.multiply(ori_error, kp[k, 3:6]) + np.multiply(vel_ori_error, kd[k, 3:6])
    lambda_full, lambda_pos, lambda_ori, nullspace = lambdas(mass, j_full, j_pos, j_ori)
    wrench = np.empty(6)
    if arms_int[k, 2] == 1:
        wrench[:3] = mv(lambda_pos, desired_force)
        wrench[3:] = mv(lambda_ori, desired_torque)
    else:
        wrench[:3] = desired_force
        wrench[3:] = desired_torque
        wrench = mv(lambda_full, wrench)
    bias = np.empty(nj)
    for c in range(nj):
        bias[c] = qfrc_bias[qv[c]]
    torques = mv(j_full.T.copy(), wrench) + bias
    torques += nullspace_torques(mass, nullspace, initial_joint[k, :nj], joint_pos, joint_vel)
    for c in range(nj):
        ctrl[act_idx[k, c]] = min(max(torques[c], act_low[k, c]), act_high[k, c])
    out_torques[k, :nj] = torques


@numba.njit(cache=True)
def arm_substep(
    model: int,
    data: int,
    k: int,
    refs_only: int,
    sim: tuple[np.ndarray, ...],
    arms: tuple[np.ndarray, ...],
    goals: tuple[np.ndarray, ...],
    jacs: tuple[np.ndarray, ...],
    outs: tuple[np.ndarray, ...],
) -> None:  # pragma: no cover - compiled
    """Arm k's part of a substep: `arm_state`, then `arm_torques` unless `refs_only` (the
    arrays of `substeps`, grouped as it groups them)."""
    qpos, qvel, site_xpos, site_xmat, full_m, qfrc_bias, ctrl = sim
    arms_int, qvel_idx, qpos_idx, act_idx, act_low, act_high = arms
    kp, kd, goal_pos, goal_ori, initial_joint = goals
    jacp, jacr, base_jacp, base_jacr = jacs
    out_ref, out_ori, out_jfull, out_mass, out_torques, out_joint = outs
    arm_state(
        model,
        data,
        k,
        qpos,
        qvel,
        site_xpos,
        site_xmat,
        full_m,
        arms_int,
        qvel_idx,
        qpos_idx,
        jacp,
        jacr,
        out_ref,
        out_ori,
        out_jfull,
        out_mass,
        out_joint,
    )
    if not refs_only:
        arm_torques(
            model,
            data,
            k,
            qvel,
            qfrc_bias,
            ctrl,
            arms_int,
            qvel_idx,
            act_idx,
            act_low,
            act_high,
            kp,
            kd,
            goal_pos,
            goal_ori,
            initial_joint,
            base_jacp,
            base_jacr,
            out_ref,
            out_ori,
            out_jfull,
            out_mass,
            out_joint,
            out_torques,
        )


@numba.njit(cache=True)
def substeps(
    model: int,
    data: int,
    count: int,
    first_step1: int,
    last_step2: int,
    refs_only: int,
    qpos: np.ndarray,
    qvel: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    qm: np.ndarray,
    qfrc_bias: np.ndarray,
    ctrl: np.ndarray,
    arms_int: np.ndarray,
    qvel_idx: np.ndarray,
    qpos_idx: np.ndarray,
    act_idx: np.ndarray,
    act_low: np.ndarray,
    act_high: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    goal_pos: np.ndarray,
    goal_ori: np.ndarray,
    initial_joint: np.ndarray,
    full_m: np.ndarray,
    jacp: np.ndarray,
    jacr: np.ndarray,
    base_jacp: np.ndarray,
    base_jacr: np.ndarray,
    out_ref: np.ndarray,
    out_ori: np.ndarray,
    out_jfull: np.ndarray,
    out_mass: np.ndarray,
    out_torques: np.ndarray,
    out_joint: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """`count` substeps of robosuite's loop (`envs.fast_step`); the first without its
    `mj_step1` unless `first_step1`, the last without its `mj_step2` unless `last_step2`.
    `refs_only`: the controllers' state alone (`Controller.update`), no torques, no step.

    arms_int[k] = (eef site, base-center site, uncoupled 0/1, base frame 0/1, n joints).
    Per arm k, rows of the index / gain / goal arrays; `out_*` keep the last substep's
    controller state for the write-back.
    """
    sim = (qpos, qvel, site_xpos, site_xmat, full_m, qfrc_bias, ctrl)  # MjData's, this substep's mass matrix
    arms = (arms_int, qvel_idx, qpos_idx, act_idx, act_low, act_high)  # indices, actuator ranges
    goals = (kp, kd, goal_pos, goal_ori, initial_joint)  # the controllers' gains and goals
    jacs = (jacp, jacr, base_jacp, base_jacr)  # Jacobian buffers
    outs = (out_ref, out_ori, out_jfull, out_mass, out_torques, out_joint)
    for i in range(count):
        if i > 0 or first_step1:
            mj_step1(model, data)
        mj_full_m(model, full_m.ctypes.data, qm.ctypes.data)
        for k in range(arms_int.shape[0]):
            arm_substep(model, data, k, refs_only, sim, arms, goals, jacs, outs)
        if not refs_only and (i < count - 1 or last_step2):
            mj_step2(model, data)
