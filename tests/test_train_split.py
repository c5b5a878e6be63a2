"""Train/validation split: by index, stable while the dataset file is still growing."""
import numpy as np
import pytest

from tools.train.data import split_indices


def test_split_every_kth_capped():
    train, val = split_indices(np.arange(100), 100, 0.1, 5)
    assert list(val) == [9, 19, 29, 39, 49]
    assert len(train) == 95 and not set(train) & set(val)


def test_split_stable_while_growing():
    full_train, full_val = split_indices(np.arange(1000), 1000, 0.05, 300)
    part_train, part_val = split_indices(np.arange(333), 1000, 0.05, 300)
    assert set(part_val) <= set(full_val) and set(part_train) <= set(full_train)
    assert len(full_val) == 50


def test_split_too_small():
    with pytest.raises(ValueError):
        split_indices(np.array([1]), 2, 0.5, 10)
