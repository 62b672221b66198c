import numpy as np
from PIL import Image

from vizcraft.corpus import Corpus
from vizcraft.demo import run_demo
from vizcraft.synthetic import fixture_corpus_truth


def test_demo_builds_the_procedural_corpus_and_contact_sheet(tmp_path):
    result = run_demo(tmp_path / "demo", per_category=1)
    assert result["failed"] == []
    corpus = Corpus(result["outputs"]["corpus"])
    truths = fixture_corpus_truth(result["outputs"]["models"])
    assert len(corpus.names()) == len(truths) >= 9
    sheet = np.asarray(Image.open(result["outputs"]["hierarchy_levels"]).convert("RGB"))
    assert sheet.shape[1] > 1000 and sheet.shape[0] > 500
    assert len(np.unique(sheet.reshape(-1, 3)[::97], axis=0)) > 100  # rendered, coloured content
    for key in ("blend_sequence", "blend_matrix"):
        img = np.asarray(Image.open(result["outputs"][key]).convert("RGB"))
        assert len(np.unique(img.reshape(-1, 3)[::53], axis=0)) > 50
    assert result["outputs"]["blend_half"].endswith(".glb")
    pair = np.asarray(Image.open(result["outputs"]["reshape_before_after"]).convert("RGB"))
    half = pair.shape[1] // 2
    assert np.abs(pair[:, :half].astype(int) - pair[:, half:].astype(int)).max() > 50   # reshaped
    from vizcraft.video import FrameSource

    video = FrameSource(result["outputs"]["reshape_video_before_after"])
    assert len(video) == 12 and video.info.width == 2 * 320
    from vizcraft.augment.annotations import load_annotations

    augmented = load_annotations(result["outputs"]["augment_annotations"])
    assert len(augmented) == 12 and all(e.path.exists() and e.people for e in augmented)
    sheet = np.asarray(Image.open(result["outputs"]["augment_contact_sheet"]).convert("RGB"))
    assert sheet.shape[0] > 500 and len(np.unique(sheet.reshape(-1, 3)[::53], axis=0)) > 50
    # running it again reuses the analysed corpus
    again = run_demo(tmp_path / "demo", per_category=1, tools=())
    assert again["analysed"] == 0 and again["unchanged"] == len(truths)
