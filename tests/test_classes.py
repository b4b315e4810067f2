import pytest

from queryocc_pl import classes


def test_occ3d_and_trained_tables() -> None:
    assert classes.NUM_OCC3D_CLASSES == 18
    assert classes.OCC3D_CLASS_NAMES[17] == "free"
    assert classes.NUM_TRAIN_CLASSES == 15
    assert classes.TRAIN_TO_OCC3D == (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 14, 15, 16)
    assert classes.OCC3D_TO_TRAIN[0] == -1
    assert classes.OCC3D_TO_TRAIN[12] == -1
    assert classes.OCC3D_TO_TRAIN[17] == -1
    for train_id, occ_id in enumerate(classes.TRAIN_TO_OCC3D):
        assert classes.OCC3D_TO_TRAIN[occ_id] == train_id
    assert len(classes.DYNAMIC_OCC3D_IDS) == 8
    assert set(classes.DYNAMIC_CLASS_NAMES) | set(classes.STATIC_CLASS_NAMES) == set(
        classes.TRAIN_CLASS_NAMES
    )


def test_frequency_tables_and_prompts_cover_the_15_classes() -> None:
    for source in ("lidar", "pseudo"):
        freq = classes.class_frequencies(source)
        assert len(freq) == 15
        assert sum(freq) == pytest.approx(100.0, abs=0.1)
    assert (
        classes.class_frequencies("lidar")[classes.TRAIN_CLASS_NAMES.index("driveable_surface")]
        == 37.93
    )
    assert set(classes.GROUNDED_SAM_PROMPTS) == set(classes.TRAIN_CLASS_NAMES)
    with pytest.raises(ValueError, match="unknown frequency table"):
        classes.class_frequencies("radar")


def test_lidarseg_mapping_targets_valid_occ3d_ids() -> None:
    assert len(classes.LIDARSEG_TO_OCC3D) == 32
    assert set(classes.LIDARSEG_TO_OCC3D.values()) == set(range(17))
    assert classes.LIDARSEG_TO_OCC3D["vehicle.car"] == classes.OCC3D_CLASS_NAMES.index("car")
