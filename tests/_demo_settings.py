"""The miniature demo settings of tests/test_demo.py and tests/test_demo_compare.py: two
categories (so a class can be wrong), 2 training and 2 test images each, 1 domain-shift image
each, 48x64 px, 1 spp, a few steps per stage. At 48x64 a thin aeroplane can cover no texel centre
of the 16x16 texture (no visible texel: ntdm.training.faults), one of the four training samples,
so the fault bound is raised to let it be counted instead of stopping the run."""
from ntdm.demo import DemoSettings

TINY = DemoSettings(categories=("car", "aeroplane"), per_category=2, levels=("L0",), val_per_level=1,
                    test_per_level=2, height=48, width=64,
                    focal=210.0, spp=1, instances=1, heldout_instances=0, heldout_subtypes=0,
                    train_subtypes=2, nuisances=(), shift_per_level=1, shape_steps=3, shape_level=2, train_epochs=1,
                    infer_steps=2, init_batch=144, train_max_fault_fraction=0.5)
