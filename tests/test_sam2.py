"""SAM2 adapter: a tiny randomly initialised transformers Sam2Model (no download), and a
predictor object with SAM2ImagePredictor's call signature and output shapes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.torch

torch = pytest.importorskip("torch", reason="torch not installed: pip install 'geosuction[sam2]'")
transformers = pytest.importorskip(
    "transformers", reason="transformers not installed: pip install 'geosuction[sam2]'"
)
if not hasattr(transformers, "Sam2Model"):
    pytest.skip(
        f"transformers {transformers.__version__} has no Sam2Model", allow_module_level=True
    )

from geosuction.adapters import sam2 as gs_sam2  # noqa: E402


def tiny_sam2(seed=0):
    """A ~190k-parameter Sam2Model at 128 px input, randomly initialised."""
    from transformers import (
        Sam2Config,
        Sam2HieraDetConfig,
        Sam2MaskDecoderConfig,
        Sam2Model,
        Sam2PromptEncoderConfig,
        Sam2VisionConfig,
    )

    backbone = Sam2HieraDetConfig(
        hidden_size=12,
        image_size=128,
        patch_stride=4,
        patch_kernel_size=7,
        patch_padding=3,
        blocks_per_stage=[1, 1, 1, 1],
        embed_dim_per_stage=[12, 24, 48, 96],
        num_attention_heads_per_stage=[1, 1, 1, 1],
    )
    vision = Sam2VisionConfig(
        backbone_config=backbone,
        backbone_channel_list=[96, 48, 24, 12],
        backbone_feature_sizes=[[32, 32], [16, 16], [8, 8]],
        fpn_hidden_size=32,
    )
    config = Sam2Config(
        vision_config=vision,
        prompt_encoder_config=Sam2PromptEncoderConfig(
            image_size=128, patch_size=16, mask_input_channels=8, hidden_size=32
        ),
        mask_decoder_config=Sam2MaskDecoderConfig(
            hidden_size=32, mlp_dim=64, num_attention_heads=4, iou_head_hidden_dim=32
        ),
        memory_attention_hidden_size=12,
        memory_encoder_hidden_size=32,
        image_size=128,
        mask_downsampler_embed_dim=32,
        memory_fuser_embed_dim=32,
        memory_attention_num_layers=1,
        memory_attention_feed_forward_hidden_size=32,
    )
    torch.manual_seed(seed)
    return Sam2Model(config).eval()


@pytest.fixture(scope="module")
def predictor():
    return gs_sam2.TransformersSam2Predictor(tiny_sam2())


@pytest.fixture
def rgb():
    return np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)


BOXES = np.array([[10, 20, 60, 80], [70, 30, 150, 110], [0, 0, 160, 120]], float)


def test_tiny_model_one_encoding_best_of_three(predictor, rgb, monkeypatch):
    calls = {"encode": 0, "decode": []}
    model = predictor.model
    real_embed, real_forward = model.get_image_embeddings, model.forward

    def embed(*a, **k):
        calls["encode"] += 1
        return real_embed(*a, **k)

    def forward(*a, **k):
        calls["decode"].append(k)
        out = real_forward(*a, **k)
        calls["out"] = out
        return out

    monkeypatch.setattr(model, "get_image_embeddings", embed)
    monkeypatch.setattr(model, "forward", forward)
    result = gs_sam2.boxes_to_masks(rgb, BOXES, predictor=predictor)
    assert calls["encode"] == 1 and len(calls["decode"]) == 1  # all boxes in one decoder call
    sent = calls["decode"][0]["input_boxes"].numpy()[0]
    # boxes scaled to the 128 px square input
    np.testing.assert_allclose(
        sent, BOXES * [128 / 160, 128 / 120, 128 / 160, 128 / 120], rtol=1e-6
    )
    assert calls["decode"][0]["multimask_output"] is True
    assert result.masks.shape == (3, 120, 160) and result.masks.dtype == bool
    iou = calls["out"].iou_scores[0].numpy()
    np.testing.assert_array_equal(result.chosen, iou.argmax(axis=1))
    np.testing.assert_allclose(result.iou_pred, iou.max(axis=1), rtol=1e-6)
    # the chosen mask is the chosen low-res logit map upsampled and thresholded at 0
    low = calls["out"].pred_masks[0]
    for i, c in enumerate(result.chosen):
        up = torch.nn.functional.interpolate(
            low[i : i + 1, c : c + 1].float(), (120, 160), mode="bilinear", align_corners=False
        )[0, 0]
        np.testing.assert_array_equal(result.masks[i], up.numpy() > 0)
    assert set(result.timings_ms) == {"encode", "decode", "total"}


def test_predict_shapes_match_sam2_image_predictor(predictor, rgb):
    predictor.set_image(rgb)
    m, s, low = predictor.predict(box=BOXES[0], multimask_output=True)
    assert m.shape == (3, 120, 160) and s.shape == (3,) and low.shape[0] == 3
    m, s, low = predictor.predict(box=BOXES, multimask_output=True)
    assert m.shape == (3, 3, 120, 160) and s.shape == (3, 3)
    assert set(np.unique(m)) <= {0.0, 1.0}
    with pytest.raises(ValueError, match="box prompts only"):
        predictor.predict(point_coords=np.zeros((1, 2)), point_labels=np.ones(1), box=BOXES[0])


def test_predict_before_set_image_raises():
    fresh = gs_sam2.TransformersSam2Predictor(tiny_sam2(seed=1))
    with pytest.raises(RuntimeError, match="set_image"):
        fresh.predict(box=BOXES[0])


class FakeSAM2ImagePredictor:
    """Behaves like sam2's SAM2ImagePredictor: set_image, then predict(box=, multimask_output=)
    returns float 0/1 masks (N, 3, H, W) (or (3, H, W) for one box), scores (N, 3), logits.
    Output k is the box shrunk by k*4 px; the scores favour output ``favour[i]``."""

    def __init__(self, favour):
        self.favour = favour
        self.images = 0

    def set_image(self, image):
        assert image.dtype == np.uint8 and image.ndim == 3
        self.hw = image.shape[:2]
        self.images += 1

    def predict(
        self,
        point_coords=None,
        point_labels=None,
        box=None,
        mask_input=None,
        multimask_output=True,
        return_logits=False,
        normalize_coords=True,
    ):
        boxes = np.asarray(box, dtype=np.float32)
        single = boxes.ndim == 1
        boxes = boxes.reshape(-1, 4)
        h, w = self.hw
        masks = np.zeros((len(boxes), 3, h, w), np.float32)
        scores = np.full((len(boxes), 3), 0.1, np.float32)
        for i, (x0, y0, x1, y1) in enumerate(boxes.astype(int)):
            for k in range(3):
                masks[i, k, y0 + 4 * k : y1 - 4 * k, x0 + 4 * k : x1 - 4 * k] = 1
            scores[i, self.favour[i]] = 0.9
        low = np.zeros((len(boxes), 3, 64, 64), np.float32)
        if single:
            return masks[0], scores[0], low[0]
        return masks, scores, low


def test_predictor_object_with_sam2_interface(rgb):
    fake = FakeSAM2ImagePredictor(favour=[2, 0, 1])
    result = gs_sam2.boxes_to_masks(rgb, BOXES, predictor=fake)
    assert fake.images == 1
    np.testing.assert_array_equal(result.chosen, [2, 0, 1])
    assert result.masks[0].sum() == (50 - 16) * (60 - 16)
    assert result.masks[1].sum() == 80 * 80
    one = gs_sam2.boxes_to_masks(rgb, BOXES[:1], predictor=FakeSAM2ImagePredictor(favour=[1]))
    assert one.masks.shape == (1, 120, 160) and one.chosen.tolist() == [1]


def test_empty_mask_is_noted_and_no_boxes_is_fine(rgb):
    class Empty(FakeSAM2ImagePredictor):
        def predict(self, **kw):
            m, s, low = super().predict(**kw)
            m[...] = 0
            return m, s, low

    result = gs_sam2.boxes_to_masks(rgb, BOXES[:2], predictor=Empty(favour=[0, 0]))
    assert result.notes == ("sam2: box 0 gave an empty mask", "sam2: box 1 gave an empty mask")
    none = gs_sam2.boxes_to_masks(rgb, np.zeros((0, 4)), predictor=Empty(favour=[]))
    assert none.masks.shape == (0, 120, 160)


def test_wrong_predictor_shapes_raise(rgb):
    class Wrong(FakeSAM2ImagePredictor):
        def predict(self, **kw):
            m, s, low = super().predict(**kw)
            return m[:, :, :10], s, low

    with pytest.raises(ValueError, match="expected \\(N, C, H, W\\)"):
        gs_sam2.boxes_to_masks(rgb, BOXES[:2], predictor=Wrong(favour=[0, 0]))


def test_offline_load_fails_with_a_clear_message(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path))
    with pytest.raises(ValueError, match="cannot load SAM2 model 'no-such/model'"):
        gs_sam2.load_predictor("no-such/model", device="cpu")


def test_saved_tiny_model_loads_from_a_directory(tmp_path, rgb):
    tiny_sam2(seed=3).save_pretrained(tmp_path / "tiny")
    loaded = gs_sam2.load_predictor(str(tmp_path / "tiny"), device="cpu")
    result = gs_sam2.boxes_to_masks(rgb, BOXES[:1], predictor=loaded)
    assert result.masks.shape == (1, 120, 160)


def test_missing_extra_names_the_pip_command():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "try:\n    import geosuction.adapters.sam2\n"
        "except ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "pip install 'geosuction[sam2]'" in out.stdout, out.stderr


@pytest.mark.sam2_package
def test_meta_sam2_package_predictor(rgb):
    """Opt-in: Meta's sam2 package with a locally cached checkpoint (SAM2_MODEL, default
    facebook/sam2.1-hiera-tiny)."""
    import os

    pytest.importorskip("sam2", reason="Meta's sam2 package not installed")
    model = os.environ.get("SAM2_MODEL", "facebook/sam2.1-hiera-tiny")
    try:
        predictor = gs_sam2.load_predictor(model, backend="sam2", device="cpu")
    except Exception as exc:  # no checkpoint in the local cache, no network
        pytest.skip(f"cannot load {model} with the sam2 package: {exc}")
    result = gs_sam2.boxes_to_masks(rgb, BOXES[:2], predictor=predictor)
    assert result.masks.shape == (2, 120, 160) and result.masks.dtype == bool
