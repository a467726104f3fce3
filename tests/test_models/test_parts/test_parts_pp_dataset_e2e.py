"""End-to-end (slow): the tiny PP YAMLs drive the real dataset on synthetic OPV2V-R (max_cav 1), collate,
model forward + loss backward."""
import os

import pytest
import torch

from opencood_radar.config import load_hypes
from opencood_radar.registry import build_dataset, create_loss, create_model

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["pp_l", "pp_lr_a_vel_temp"])
def test_tiny_yaml_runs_on_the_dataset(tiny_opv2v, variant):
    h = load_hypes(os.path.join(ROOT, "hypes_yaml", "tiny", f"{variant}.yaml"))
    h["root_dir"] = str(tiny_opv2v / "train")
    h["validate_dir"] = str(tiny_opv2v / "test")
    ds = build_dataset(h, visualize=False, train=True)
    batch = ds.collate_batch_train([ds[len(ds) - 1], ds[len(ds) - 2]])["ego"]
    assert batch["record_len"].tolist() == [1, 1]
    if variant == "pp_l":
        assert "processed_radar" not in batch  # modality.radar false: the dataset skips radar
    else:
        r = batch["processed_radar"]["voxel_features"]
        assert r.shape[-1] == 8 and bool((r[..., 7] > 0).any())  # history points carry dt > 0
    torch.manual_seed(0)
    model = create_model(h)
    out = model(batch)
    A = h["postprocess"]["anchor_args"]["num"]
    assert out["psm"].shape == (2, A, h["postprocess"]["anchor_args"]["H"], h["postprocess"]["anchor_args"]["W"])
    B, A_, H, W = out["psm"].shape
    assert tuple(batch["label_dict"]["pos_equal_one"].shape) == (B, H, W, A_)
    assert out["rm"].shape == (B, 7 * A_, H, W)
    assert ("doppler_mask" in out) == (variant != "pp_l")
    loss = create_loss(h)(out, batch["label_dict"])
    loss.backward()
    assert torch.isfinite(loss)
