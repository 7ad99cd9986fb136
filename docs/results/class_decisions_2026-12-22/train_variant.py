"""python train.py OUT key=value ...: the demo's training recipe (DemoSettings.train_config) with changes."""
import ast, sys, time
from ntdm.demo import DemoSettings
from ntdm.training.run import train

out = sys.argv[1]
changes = {}
for kv in sys.argv[2:]:
    k, v = kv.split("=", 1)
    changes[k] = ast.literal_eval(v)
seed = changes.pop("seed", 0)
cfg = DemoSettings().train_config(seed, **changes)
t = time.perf_counter()
train("/tmp/r35/data", "/tmp/fresh2/runs/demo/shapes", out, cfg, categories=["car", "aeroplane"], progress=False)
print(f"{out}: {time.perf_counter() - t:.0f} s", flush=True)
