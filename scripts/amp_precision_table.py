"""AMP vs fp32 on the CPU (fp16 and bf16 autocast): distinct scores, score and decoded-centre differences of the
anchor head in the autocast dtype (before) and in fp32 (after), with paper-range anchors (x up to 140 m).
Run: python scripts/amp_precision_table.py"""
import torch, numpy as np
from opencood_radar.testing.synthetic_batch import make_batch
from opencood_radar.config import load_hypes
from opencood_radar.config.hypes_files import shipped_hypes
from opencood_radar.registry import create_model, create_loss, build_postprocessor
from opencood_radar.models.heads.anchor_head import AnchorHead
from opencood_radar.ops.box_coding import decode_boxes
torch.set_num_threads(1)
def plain_head(self, x): return self.cls_head(x), self.reg_head(x)
fp32_head = AnchorHead.forward
for dt in (torch.float16, torch.bfloat16):
  for v in ("where2comm_lra", "bm2cp_rca"):
    torch.manual_seed(0); h = load_hypes(shipped_hypes("tiny")[v]); m = create_model(h).eval()
    b = make_batch(h, record_len=(2,), proj_first=False, n_pillars=60)
    with torch.no_grad():
        o32 = m(b)
        res = {}
        for tag, head in (("before", plain_head), ("after", fp32_head)):
            AnchorHead.forward = head
            with torch.autocast("cpu", dtype=dt):
                o = m(b)
            AnchorHead.forward = fp32_head
            s32 = torch.sigmoid(o32["psm"]).flatten(); s = torch.sigmoid(o["psm"].float()).flatten()
            # paper-grid anchors: x up to 140 m; before = anchors cast to the output dtype
            an = torch.zeros(s.numel()//1, 7); an[:, 0] = torch.linspace(-140, 140, an.shape[0]); an[:, 1] = torch.linspace(-40, 40, an.shape[0]); an[:, 3:6] = torch.tensor([1.56, 1.6, 3.9])
            d32 = o32["rm"].permute(0,2,3,1).reshape(-1,7)[:an.shape[0]]
            d = o["rm"].permute(0,2,3,1).reshape(-1,7)[:an.shape[0]]
            if tag == "before":
                boxes = decode_boxes(d, an.to(d.dtype)).float()
            else:
                boxes = decode_boxes(d.float(), an)
            ref = decode_boxes(d32, an)
            res[tag] = dict(out_dtype=str(o["psm"].dtype).replace("torch.",""), distinct_scores=int(torch.unique(s).numel()), distinct_fp32=int(torch.unique(s32).numel()),
                            max_score_diff=float((s-s32).abs().max()), centre_err_m=float((boxes[:, :2]-ref[:, :2]).abs().max()))
        print(str(dt).replace("torch.",""), v, res)
