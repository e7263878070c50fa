import pytest
import torch
from safetensors.torch import save_file

from scanalign.errors import InputError
from scanalign.net.flow2pose import Flow2PoseNet
from scanalign.net.weights import load_weights, read_metadata, save_weights
from tests.net.helpers import pair_inputs
from tests.net.test_flow2pose import SMALL_FLOW, SMALL_POSE, small_model


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "model.safetensors"
    model = small_model(seed=1)
    save_weights(model, path, info={"step": "12"})
    return path, model


class TestRoundTrip:
    def test_a_loaded_model_predicts_exactly_what_the_saved_one_did(self, saved):
        path, model = saved
        loaded = load_weights(path)  # architecture rebuilt from the file's own config
        assert loaded.flow_config == SMALL_FLOW and loaded.pose_config == SMALL_POSE
        inputs = pair_inputs(1, 32, 40)
        with torch.no_grad():
            assert torch.equal(model.eval()(**inputs).flow, loaded.eval()(**inputs).flow)
        for key, value in model.state_dict().items():
            assert torch.equal(value, loaded.state_dict()[key])

    def test_loads_into_a_given_model_and_keeps_the_info(self, saved):
        path, model = saved
        target = small_model(seed=2)
        load_weights(path, target)
        assert torch.equal(target.pose_heads.one_step.regressor.fc[0].weight,
                           model.pose_heads.one_step.regressor.fc[0].weight)
        assert read_metadata(path)["step"] == "12"

    def test_the_same_weights_give_the_same_bytes(self, tmp_path):
        model = small_model(seed=1)
        info = {f"key{k}": str(k) for k in range(8)}
        save_weights(model, tmp_path / "a.safetensors", info)
        save_weights(model, tmp_path / "b.safetensors", dict(reversed(info.items())))
        assert (tmp_path / "a.safetensors").read_bytes() == (tmp_path / "b.safetensors").read_bytes()
        assert read_metadata(tmp_path / "b.safetensors")["key3"] == "3"


class TestBadFiles:
    def test_missing_file(self, tmp_path):
        with pytest.raises(InputError, match=r"nope\.safetensors: no such weights file"):
            load_weights(tmp_path / "nope.safetensors")

    def test_truncated_file(self, saved):
        path, _ = saved
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
        with pytest.raises(InputError, match=r"model\.safetensors: not a readable safetensors"):
            load_weights(path)

    def test_not_a_safetensors_file(self, tmp_path):
        path = tmp_path / "weights.pt"
        torch.save({"a": torch.zeros(2)}, path)
        with pytest.raises(InputError, match=r"weights\.pt: not a readable safetensors"):
            load_weights(path)

    def test_a_folder(self, tmp_path):
        with pytest.raises(InputError, match="is a folder, not a weights file"):
            load_weights(tmp_path)

    def test_safetensors_without_a_scanalign_config(self, tmp_path):
        path = tmp_path / "other.safetensors"
        save_file({"a": torch.zeros(2)}, str(path))
        with pytest.raises(InputError, match=r"other\.safetensors: not a scanalign"):
            load_weights(path)

    def test_a_config_of_the_wrong_shape(self, tmp_path):
        from scanalign.net.weights import FORMAT

        path = tmp_path / "odd.safetensors"
        save_file({"a": torch.zeros(2)}, str(path),
                  metadata={"format": FORMAT, "config": '{"flow": 3, "pose": {}}'})
        with pytest.raises(InputError, match=r"odd\.safetensors: invalid config in its metadata"):
            load_weights(path)

    def test_tensors_of_another_type(self, saved, tmp_path):
        from safetensors import safe_open

        path, _ = saved
        with safe_open(str(path), framework="pt") as f:
            metadata, state = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
        first = sorted(state)[0]
        state[first] = state[first].double()
        doubled = tmp_path / "doubled.safetensors"
        save_file(state, str(doubled), metadata=metadata)
        with pytest.raises(InputError, match=rf"doubled\.safetensors: weights of another architecture "
                                             rf"\(type file vs model: {first} torch.float64"):
            load_weights(doubled)

    def test_another_architecture(self, saved):
        path, _ = saved
        with pytest.raises(InputError, match=r"model\.safetensors: weights of another archi"
                                             r"tecture \(.*shape file vs model"):
            load_weights(path, Flow2PoseNet())
