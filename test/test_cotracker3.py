"""CoTracker3 port: conformance with the official implementation's outputs (the fixture)."""

import json

import numpy as np
import pytest
import torch

from conftest import shared_dir
from tadf_ros.cotracker3 import fixture_state_dict, load_model, run_protocol
from tadf_ros.cotracker3.model import CoTracker3Online

FIXTURE = shared_dir() / 'cotracker3_fixture'
needs_fixture = pytest.mark.skipif(not (FIXTURE / 'keys.json').exists(),
                                   reason=f'no CoTracker3 fixture at {FIXTURE}')


@pytest.fixture(scope='module')
def fixture():
    keys = json.loads((FIXTURE / 'keys.json').read_text())
    return {'keys': keys, 'state': fixture_state_dict(keys),
            'video': np.load(FIXTURE / 'video.npy'), 'queries': np.load(FIXTURE / 'queries.npy'),
            'reference': dict(np.load(FIXTURE / 'reference.npz'))}


@needs_fixture
def test_state_dict_layout_is_the_official_one(fixture):
    ours = [(name, list(tensor.shape)) for name, tensor in CoTracker3Online().state_dict().items()]
    assert ours == [(name, list(shape)) for name, shape in fixture['keys']]


@needs_fixture
def test_protocol_reproduces_the_official_outputs(fixture):
    result = run_protocol(fixture['state'], fixture['video'], fixture['queries'])
    reference = fixture['reference']
    assert result['tracks'].shape == reference['tracks'].shape == (32, 25, 2)
    assert np.abs(result['tracks'] - reference['tracks']).max() < 1e-2
    assert np.abs(result['visibility'] - reference['visibility']).max() < 1e-3
    assert np.abs(result['confidence'] - reference['confidence']).max() < 1e-3


def _own_keys():
    return [(name, list(t.shape)) for name, t in CoTracker3Online().state_dict().items()]


def test_loading_is_strict():
    state = fixture_state_dict(_own_keys())
    load_model(state)
    del state['corr_mlp.fc1.bias']
    with pytest.raises(RuntimeError, match='corr_mlp.fc1.bias'):
        load_model(state)


def test_output_shapes_and_ranges():
    rng = np.random.default_rng(0)
    video = rng.integers(0, 256, (16, 32, 48, 3), dtype=np.uint8)
    queries = np.array([[0, 10, 10], [0, 30, 20], [0, 5, 25]], np.float32)
    result = run_protocol(fixture_state_dict(_own_keys(), seed=1), video, queries)
    assert result['tracks'].shape == (16, 3, 2) and result['tracks'].dtype == np.float32
    for name in ('visibility', 'confidence'):
        assert result[name].shape == (16, 3)
        assert (result[name] >= 0).all() and (result[name] <= 1).all()
    assert np.isfinite(result['tracks']).all()


def test_chunks_must_fit_the_window():
    model = load_model(fixture_state_dict(_own_keys()))
    with pytest.raises(ValueError, match='at most 16'):
        model.forward_online(torch.zeros(1, 17, 3, 32, 32), torch.zeros(1, 1, 3))
    with pytest.raises(ValueError, match='multiple of 4'):
        model.forward_online(torch.zeros(1, 16, 3, 30, 32), torch.zeros(1, 1, 3))
