"""The data_augment list through the dataset's augmentation hook (``_augment``) and a real __getitem__."""
import numpy as np
import pytest

from data_synth import tiny_hypes

from opencood_radar.data.augment import augment_sample, dataset_augmentor
from opencood_radar.errors import ConfigError

AUGS = [{"NAME": "random_world_flip", "ALONG_AXIS_LIST": ["x", "y"]},
        {"NAME": "random_world_rotation", "WORLD_ROT_ANGLE": [-0.78539816, 0.78539816]},
        {"NAME": "random_world_scaling", "WORLD_SCALE_RANGE": [0.95, 1.05]},
        {"NAME": "lisa_weather", "CONDITIONS": [{"condition": "fog", "p": 0.5, "visibility": 30.0},
                                                {"condition": "heavy_rain", "p": 0.5}]},
        {"NAME": "radar_artefacts", "DOPPLER_NOISE_STD": 0.1, "DROPOUT_PROB": 0.05, "GHOST_RATE": 0.02,
         "ALIAS_SPEED": 20.0}]


def _dataset_class():
    from opencood_radar.data import RadarIntermediateFusionDataset

    class Augmented(RadarIntermediateFusionDataset):
        def _augment(self, sample, rng):
            augment_sample(self, sample, rng)
    return Augmented


def test_all_augmentations_through_getitem_are_seeded(synth_root):
    cls = _dataset_class()
    h = tiny_hypes(synth_root["split_dir"], modality=(True, True, True), data_augment=AUGS)
    ds = cls(h, train=True)
    plain = cls(tiny_hypes(synth_root["split_dir"], modality=(True, True, True)), train=True)
    assert dataset_augmentor(ds).names == [a["NAME"] for a in AUGS]
    a, b = ds[1]["ego"], ds[1]["ego"]
    for k in ("processed_lidar", "processed_radar"):
        for x, y in zip(a[k], b[k]):
            assert all(np.array_equal(x[f], y[f]) for f in x)
    assert np.array_equal(a["image_inputs"][0]["imgs"], b["image_inputs"][0]["imgs"])
    assert np.array_equal(a["lidar_pose"], b["lidar_pose"])
    p = plain[1]["ego"]
    assert not np.array_equal(a["processed_radar"][0]["voxel_features"], p["processed_radar"][0]["voxel_features"])
    ds.set_epoch(1)                                              # another epoch draws other augmentations
    c = ds[1]["ego"]
    assert not np.array_equal(c["lidar_pose"], a["lidar_pose"]) or \
        not np.array_equal(c["processed_radar"][0]["voxel_features"], a["processed_radar"][0]["voxel_features"])
    batch = ds.collate_batch_train([ds[0], ds[2]])["ego"]
    assert batch["processed_radar"]["voxel_features"].shape[-1] == 8
    # validation data is never augmented
    v = cls(h, train=False)
    assert not dataset_augmentor(v)
    q = v[1]["ego"]
    assert np.array_equal(q["processed_radar"][0]["voxel_features"],
                          cls(tiny_hypes(synth_root["split_dir"], modality=(True, True, True)),
                              train=False)[1]["ego"]["processed_radar"][0]["voxel_features"])


def test_bad_list_fails_when_the_augmentor_is_built(synth_root):
    cls = _dataset_class()
    ds = cls(tiny_hypes(synth_root["split_dir"], data_augment=[{"NAME": "random_world_spin"}]), train=True)
    with pytest.raises(ConfigError, match="random_world_spin"):
        dataset_augmentor(ds)
