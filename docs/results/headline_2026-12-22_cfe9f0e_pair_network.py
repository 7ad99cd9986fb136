"""The demo's tuned network (a fresh clone's make demo at 2590dfa) on test and shift, 96 images per
level, paired with NTDM's per-image results given on the command line:
python net_n96.py OUT TEST_INFER_DIR SHIFT_INFER_DIR"""
import sys
from ntdm.baselines.feedforward import evaluate_feedforward, load_feedforward
from ntdm.evaluation.run import evaluate_runs

out, test_dir, shift_dir = sys.argv[1:4]
net = load_feedforward("/tmp/fresh2/runs/demo/baselines/pose+class")
data = "/tmp/r35/data"
levels = ("L0", "L1", "L2", "L3")
for split, d in (("test", test_dir), ("shift", shift_dir)):
    subsets = levels + (("shape", "subtype") if split == "test" else ())
    scores = evaluate_feedforward(net, data, subsets, split=split)
    evaluate_runs({"NTDM (mitsuba)": d}, data, f"{out}/{split}", split=split,
                  extra={"Res-Pose+Class (one network)": scores}, seed=0)
    print(split, "done", flush=True)
