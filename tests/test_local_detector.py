"""Local open-vocabulary detector: a tiny randomly initialised OWLv2 with an in-memory
tokenizer (no download), through the real Owlv2Processor pre- and post-processing."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.torch

torch = pytest.importorskip("torch", reason="torch not installed: pip install 'geosuction[detect]'")
pytest.importorskip(
    "transformers", reason="transformers not installed: pip install 'geosuction[detect]'"
)
pytest.importorskip("PIL", reason="pillow not installed: pip install 'geosuction[detect]'")

from geosuction.adapters import local_detector as ld  # noqa: E402


def _byte_chars():
    keep = (
        list(range(ord("!"), ord("~") + 1))
        + list(range(ord("¡"), ord("¬") + 1))
        + list(range(ord("®"), ord("ÿ") + 1))
    )
    chars, extra = keep[:], 0
    for b in range(256):
        if b not in keep:
            keep.append(b)
            chars.append(256 + extra)
            extra += 1
    return [chr(c) for c in chars]


def tiny_owlv2(seed=0):
    """A ~77k-parameter OWLv2 at 64 px with a byte-level CLIP tokenizer and no merges."""
    from transformers import CLIPTokenizer, Owlv2Config, Owlv2ForObjectDetection, Owlv2Processor
    from transformers.models.owlv2.image_processing_pil_owlv2 import Owlv2ImageProcessorPil

    vocab = {}
    for c in _byte_chars():
        vocab[c] = len(vocab)
    for c in _byte_chars():
        vocab[c + "</w>"] = len(vocab)
    for t in ("<|startoftext|>", "<|endoftext|>"):
        vocab[t] = len(vocab)
    tokenizer = CLIPTokenizer(vocab=vocab, merges=[], model_max_length=16)
    config = Owlv2Config(
        text_config=dict(
            vocab_size=len(vocab),
            hidden_size=32,
            intermediate_size=37,
            num_hidden_layers=2,
            num_attention_heads=4,
            max_position_embeddings=16,
            bos_token_id=vocab["<|startoftext|>"],
            eos_token_id=vocab["<|endoftext|>"],
            pad_token_id=vocab["<|endoftext|>"],
        ),
        vision_config=dict(
            hidden_size=32,
            intermediate_size=37,
            num_hidden_layers=2,
            num_attention_heads=4,
            image_size=64,
            patch_size=16,
        ),
        projection_dim=32,
    )
    torch.manual_seed(seed)
    model = Owlv2ForObjectDetection(config).eval()
    processor = Owlv2Processor(
        image_processor=Owlv2ImageProcessorPil(size={"height": 64, "width": 64}),
        tokenizer=tokenizer,
    )
    return ld.LocalDetector(
        model=model, processor=processor, device=torch.device("cpu"), name="tiny-owlv2"
    )


GDINO_VOCAB = [
    "[PAD]",
    "[UNK]",
    "[CLS]",
    "[SEP]",
    "[MASK]",
    ".",
    "a",
    "carton",
    "milk",
    "bottle",
    "juice",
    "crushed",
    "drink",
    "an",
    "aseptic",
    "beverage",
]


def tiny_grounding_dino(seed=0):
    """A ~380k-parameter Grounding DINO (Swin + BERT, 64 px) with an in-memory BERT vocabulary."""
    from transformers import (
        BertConfig,
        BertTokenizer,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        SwinConfig,
    )
    from transformers.models.grounding_dino.image_processing_pil_grounding_dino import (
        GroundingDinoImageProcessorPil,
    )

    tokenizer = BertTokenizer(vocab={w: i for i, w in enumerate(GDINO_VOCAB)})
    config = GroundingDinoConfig(
        backbone_config=SwinConfig(
            image_size=64,
            patch_size=4,
            embed_dim=16,
            depths=[1, 1, 1, 1],
            num_heads=[1, 1, 1, 1],
            window_size=4,
            out_indices=[2, 3, 4],
        ),
        text_config=BertConfig(
            vocab_size=len(GDINO_VOCAB),
            hidden_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            intermediate_size=37,
            max_position_embeddings=64,
        ),
        d_model=32,
        encoder_layers=1,
        decoder_layers=2,
        encoder_attention_heads=2,
        decoder_attention_heads=2,
        encoder_ffn_dim=32,
        decoder_ffn_dim=32,
        num_queries=10,
        num_feature_levels=3,
        encoder_n_points=2,
        decoder_n_points=2,
        max_text_len=32,
        use_timm_backbone=False,
    )
    torch.manual_seed(seed)
    model = GroundingDinoForObjectDetection(config).eval()
    processor = GroundingDinoProcessor(
        image_processor=GroundingDinoImageProcessorPil(
            size={"shortest_edge": 64, "longest_edge": 96}
        ),
        tokenizer=tokenizer,
    )
    return ld.LocalDetector(
        model=model, processor=processor, device=torch.device("cpu"), name="tiny-gdino"
    )


@pytest.fixture(scope="module")
def detector():
    return tiny_owlv2()


@pytest.fixture
def rgb():
    return np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)


def iou_matrix(a, b):
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = lambda z: (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])  # noqa: E731
    return inter / (area(a)[:, None] + area(b)[None, :] - inter)


def test_tiny_model_end_to_end(detector, rgb):
    queries = ("a milk carton", "a crushed carton")
    det = ld.detect_boxes(rgb, queries, detector=detector, threshold=0.0, nms_iou=0.3)
    n = det.boxes_xyxy.shape[0]
    assert n >= 1 and det.scores.shape == (n,) and len(det.labels) == n
    assert set(det.labels) <= set(queries)
    b = det.boxes_xyxy
    assert np.all(b[:, 0] >= 0) and np.all(b[:, 2] <= 160) and np.all(b[:, 1] >= 0)
    assert np.all(b[:, 3] <= 120)
    assert np.all(b[:, 2] - b[:, 0] >= 2) and np.all(b[:, 3] - b[:, 1] >= 2)
    assert np.all(np.diff(det.scores) <= 0)  # best first
    iou = iou_matrix(b, b)
    np.fill_diagonal(iou, 0)
    assert iou.max() <= 0.3 + 1e-9
    assert det.meta["queries"] == list(queries) and det.timings_ms["total"] > 0


class KnownOutputs(torch.nn.Module):
    """Runs the tiny model, then replaces its boxes and logits with known ones."""

    def __init__(self, model, pred_boxes, logits):
        super().__init__()
        self.inner = model
        self.config = model.config
        self.pred_boxes = torch.tensor(pred_boxes, dtype=torch.float32)
        self.logits = torch.tensor(logits, dtype=torch.float32)

    def forward(self, **inputs):
        out = self.inner(**inputs)
        n = out.pred_boxes.shape[1]
        boxes = out.pred_boxes.clone()
        logits = torch.full_like(out.logits, -10.0)
        boxes[0, : len(self.pred_boxes)] = self.pred_boxes
        logits[0, : len(self.logits)] = self.logits
        assert boxes.shape[1] == n
        out.pred_boxes, out.logits = boxes, logits
        return out


def test_boxes_map_to_original_pixels_through_square_padding(detector, rgb):
    # 120x160 image: OWLv2 pads it to 160x160 (bottom), so normalised y is over 160 px.
    pred = [
        [0.5, 0.25, 0.25, 0.25],  # (cx, cy, w, h) -> xyxy (60, 20, 100, 60)
        [0.5, 0.9, 0.2, 0.1],
    ]  # centre at y=144, inside the padding: clipped away
    logits = [[-10.0, 5.0], [6.0, -10.0]]
    known = ld.LocalDetector(
        KnownOutputs(detector.model, pred, logits), detector.processor, detector.device, "known"
    )
    det = ld.detect_boxes(rgb, ["a milk carton", "a juice carton"], detector=known, threshold=0.5)
    np.testing.assert_allclose(det.boxes_xyxy, [[60, 20, 100, 60]], atol=1e-4)
    assert det.labels == ("a juice carton",)
    np.testing.assert_allclose(det.scores, [1 / (1 + np.exp(-5.0))], rtol=1e-6)
    assert any("dropped 1 of 2 boxes" in n for n in det.notes)


def test_queries_from_prompt():
    assert ld.queries_from_prompt(None) == ld.DEFAULT_QUERIES
    assert ld.queries_from_prompt("milk cartons, juice cartons; cans") == (
        "milk cartons",
        "juice cartons",
        "cans",
    )
    assert ld.queries_from_prompt("bags", "# my queries\na bottle\n{prompt}\n") == (
        "a bottle",
        "bags",
    )
    assert ld.queries_from_prompt(None, "a tray\n") == ("a tray",)
    with pytest.raises(ValueError, match="no \\{prompt\\} line"):
        ld.queries_from_prompt("bags", "a tray\n")
    with pytest.raises(ValueError, match="holds no queries"):
        ld.queries_from_prompt(None, "# nothing\n\n")


def test_nms_keeps_best_and_disjoint():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 9]], float)
    scores = np.array([0.5, 0.9, 0.3, 0.4])
    assert ld.nms_xyxy(boxes, scores, 0.5).tolist() == [1, 2]
    assert ld.nms_xyxy(boxes, scores, 0.99).tolist() == [1, 0, 3, 2]
    assert ld.nms_xyxy(np.zeros((0, 4)), np.zeros(0), 0.5).tolist() == []


def test_bad_arguments(detector, rgb):
    with pytest.raises(ValueError, match="queries must be non-empty"):
        ld.detect_boxes(rgb, ["ok", " "], detector=detector)
    with pytest.raises(ValueError, match="threshold"):
        ld.detect_boxes(rgb, ["ok"], detector=detector, threshold=2.0)


def test_saved_tiny_detector_loads_offline(tmp_path, rgb, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    tiny = tiny_owlv2(seed=2)
    tiny.model.save_pretrained(tmp_path / "owl")
    tiny.processor.save_pretrained(tmp_path / "owl")
    loaded = ld.load_detector(str(tmp_path / "owl"), device="cpu")
    a = ld.detect_boxes(rgb, ["a carton"], detector=loaded, threshold=0.0)
    b = ld.detect_boxes(rgb, ["a carton"], detector=tiny, threshold=0.0)
    np.testing.assert_allclose(a.boxes_xyxy, b.boxes_xyxy, atol=1e-4)
    with pytest.raises(ValueError, match="cannot load detector model 'no-such/owl'"):
        ld.load_detector("no-such/owl", device="cpu")


def test_missing_extra_names_the_pip_command():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "try:\n    import geosuction.adapters.local_detector\n"
        "except ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "pip install 'geosuction[detect]'" in out.stdout, out.stderr


@pytest.fixture(scope="module")
def gdino():
    return tiny_grounding_dino()


def test_tiny_grounding_dino_end_to_end(gdino, rgb):
    queries = ("a milk carton", "a bottle")
    det = ld.detect_boxes(
        rgb, queries, detector=gdino, threshold=0.0, text_threshold=0.0, nms_iou=0.3
    )
    n = det.boxes_xyxy.shape[0]
    assert n >= 1 and len(det.labels) == n and det.meta["model_type"] == "grounding-dino"
    b = det.boxes_xyxy
    assert np.all(b >= 0) and np.all(b[:, [0, 2]] <= 160) and np.all(b[:, [1, 3]] <= 120)
    iou = iou_matrix(b, b)
    np.fill_diagonal(iou, 0)
    assert iou.max() <= 0.3 + 1e-9


def test_grounding_dino_known_outputs_map_to_pixels_and_phrases(gdino, rgb):
    # caption "a milk carton. a bottle." -> tokens [CLS] a milk carton . a bottle . [SEP]
    n_tok = 32
    logits = np.full((2, n_tok), -10.0)
    logits[0, [5, 6]] = 4.0  # box 0 matches "a bottle"
    logits[1, [2, 3]] = 3.0  # box 1 matches "milk carton"
    pred = [
        [0.5, 0.5, 0.25, 0.5],  # -> xyxy (60, 30, 100, 90) on 160x120
        [0.25, 0.25, 0.2, 0.2],
    ]  # -> (24, 18, 56, 42)

    class Known(KnownOutputs):
        def forward(self, **inputs):
            out = self.inner(**inputs)
            boxes = out.pred_boxes.clone()
            lg = torch.full_like(out.logits, -10.0)
            boxes[0, :2] = self.pred_boxes
            lg[0, :2, : self.logits.shape[1]] = self.logits[:, : lg.shape[2]]
            out.pred_boxes, out.logits = boxes, lg
            return out

    known = ld.LocalDetector(Known(gdino.model, pred, logits), gdino.processor, gdino.device, "k")
    det = ld.detect_boxes(rgb, ["a milk carton", "a bottle"], detector=known, threshold=0.5)
    np.testing.assert_allclose(det.boxes_xyxy, [[60, 30, 100, 90], [24, 18, 56, 42]], atol=1e-3)
    assert det.labels == ("a bottle", "a milk carton")
    np.testing.assert_allclose(det.scores, 1 / (1 + np.exp(-np.array([4.0, 3.0]))), rtol=1e-6)


def test_saved_grounding_dino_loads_offline(tmp_path, rgb, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    tiny = tiny_grounding_dino(seed=1)
    tiny.model.save_pretrained(tmp_path / "gd")
    tiny.processor.save_pretrained(tmp_path / "gd")
    loaded = ld.load_detector(str(tmp_path / "gd"), device="cpu")
    assert loaded.model.config.model_type == "grounding-dino"
    a = ld.detect_boxes(rgb, ["a carton"], detector=loaded, threshold=0.0, text_threshold=0.0)
    b = ld.detect_boxes(rgb, ["a carton"], detector=tiny, threshold=0.0, text_threshold=0.0)
    np.testing.assert_allclose(a.boxes_xyxy, b.boxes_xyxy, atol=1e-3)
