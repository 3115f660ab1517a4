"""Suite-wide test settings: small thread pools (CI has 2 cores), headless plotting, no network; the DDP runner."""

import multiprocessing
import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


import pytest  # noqa: E402


@pytest.fixture
def run_ddp_workers(tmp_path):
    """``run(worker, nprocs=2, timeout_s=120)`` starts ``worker(rank, world_size, init_file, out_dir)`` in ``nprocs``
    processes (fork where available) with ``out_dir = tmp_path``, and fails the test instead of hanging."""
    import torch.multiprocessing as mp

    def run(worker, nprocs: int = 2, timeout_s: int = 120) -> None:
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        context = mp.start_processes(worker, args=(nprocs, str(tmp_path / "init"), str(tmp_path)), nprocs=nprocs,
                                     join=False, start_method=method)
        for _ in range(timeout_s):
            if context.join(timeout=1):
                return
        for process in context.processes:
            process.kill()
        pytest.fail(f"DDP workers did not finish within {timeout_s} s")

    return run


# A fake SMPL-X model (the real model files are licensed and never shipped).
SMPLX_V, SMPLX_J = 10475, 55
SMPLX_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
                 20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
                 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53]


def fake_rest_joints():
    """A 55-joint rest skeleton: our 24-joint rest pose for the body, fingers fanned out past the wrists."""
    import numpy as np

    from mamihoi.body import skeleton as S

    body = S.rest_pose_joints().double().numpy()
    joints = np.zeros((SMPLX_J, 3))
    joints[:22] = body[:22]
    joints[22:25] = body[15] + [[0, -0.05, 0.0], [0.03, -0.08, 0.03], [-0.03, -0.08, 0.03]]
    for side, wrist, first in ((1.0, 20, 25), (-1.0, 21, 40)):
        for finger in range(5):
            for seg in range(3):
                j = first + 3 * finger + seg
                joints[j] = body[wrist] + [side * (0.09 + 0.03 * seg), 0.02 * (finger - 2), -0.01]
    return joints


@pytest.fixture(scope="session")
def fake_smplx(tmp_path_factory):
    """A fake SMPL-X model with the real file layout and 55-joint tree; every vertex rigidly bound to one joint.
    ``(model_folder, v_template [V, 3], owner [V])``: vertex i follows joint ``owner[i]`` (skinning weight 1)."""
    import numpy as np

    from mamihoi.body.smplx_body import smplx_model_file

    rng = np.random.default_rng(0)
    joints = fake_rest_joints()
    owner = np.arange(SMPLX_V) % SMPLX_J
    v_template = joints[owner] + rng.normal(scale=0.01, size=(SMPLX_V, 3))
    regressor = np.zeros((SMPLX_J, SMPLX_V))
    regressor[owner, np.arange(SMPLX_V)] = 1.0
    regressor /= regressor.sum(1, keepdims=True)
    weights = np.zeros((SMPLX_V, SMPLX_J))
    weights[np.arange(SMPLX_V), owner] = 1.0
    kintree = np.stack([np.array(SMPLX_PARENTS), np.arange(SMPLX_J)]).astype(np.int64)
    kintree[0, 0] = -1
    shapedirs = np.zeros((SMPLX_V, 3, 20))
    shapedirs[:, 2, 0] = 0.01  # beta_0 lifts everything by 1 cm
    root = tmp_path_factory.mktemp("body_models")
    path = smplx_model_file(root, "neutral")
    path.parent.mkdir(parents=True)
    np.savez(path, v_template=v_template, f=np.arange(SMPLX_V - SMPLX_V % 3).reshape(-1, 3).astype(np.int64),
             J_regressor=regressor.astype(np.float32), weights=weights.astype(np.float32), kintree_table=kintree,
             shapedirs=shapedirs, posedirs=np.zeros((SMPLX_V, 3, 486), np.float32), hands_componentsl=np.eye(45),
             hands_componentsr=np.eye(45),
             hands_meanl=np.zeros(45), hands_meanr=np.zeros(45), lmk_faces_idx=np.arange(51, dtype=np.int64),
             lmk_bary_coords=np.full((51, 3), 1 / 3))
    return root, v_template, owner
