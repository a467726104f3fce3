"""``opencood-radar truckscenes-prepare``: fixed-seed 80/10/10 split folders of MAN TruckScenes (Table 6 data)."""
from opencood_radar.data.truckscenes_dataset import add_prepare_arguments, run_prepare


def add_arguments(parser) -> None:
    add_prepare_arguments(parser)


def run(args) -> int:
    return run_prepare(args)
