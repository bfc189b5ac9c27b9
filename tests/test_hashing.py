"""Content digests: `colour_sha256` sees pixels, not the bytes any one encoder wrote."""

from __future__ import annotations

import cv2
import numpy as np

from peduncle.hashing import colour_sha256


def _image(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (12, 16, 3), dtype=np.uint8)


def test_colour_digest_is_of_the_pixels_whatever_the_encoder_wrote():
    img = _image()
    fast = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1].tobytes()
    small = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 9])[1].tobytes()
    assert fast != small
    decoded = [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR) for b in (fast, small)]
    assert colour_sha256(decoded[0]) == colour_sha256(decoded[1]) == colour_sha256(img)
    assert colour_sha256(_image(1)) != colour_sha256(img)
    assert colour_sha256(img.reshape(16, 12, 3)) != colour_sha256(img)  # same bytes, other shape


def test_colour_digest_reads_grey_alpha_and_16_bit_as_imread_colour_does():
    grey = _image()[:, :, 0]
    for stored in (grey, cv2.cvtColor(grey, cv2.COLOR_GRAY2BGRA), grey.astype(np.uint16) << 8):
        png = cv2.imencode(".png", stored)[1]
        as_image = cv2.imdecode(png, cv2.IMREAD_COLOR)  # what ingest-images reads
        as_frame = cv2.imdecode(png, cv2.IMREAD_UNCHANGED)  # what a recording's frame keeps
        assert colour_sha256(as_frame) == colour_sha256(as_image)


def test_an_image_of_one_colour_has_no_digest():
    """Blank frames (a lens cap) of unrelated recordings are alike: they identify nothing."""
    assert colour_sha256(np.zeros((4, 5, 3), np.uint8)) is None
    assert colour_sha256(np.full((4, 5), 7, np.uint8)) is None
    assert colour_sha256(np.full((4, 5, 3), (30, 30, 200), np.uint8)) is None
    one = np.zeros((4, 5, 3), np.uint8)
    one[0, 0, 2] = 1
    assert colour_sha256(one) is not None


def test_a_lossy_copy_keeps_its_perceptual_hash_and_other_frames_do_not():
    from peduncle.hashing import PHASH_NEAR_BITS, colour_phash, near_phashes

    rng = np.random.default_rng(0)
    frames = [
        cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3), np.uint8), (15, 15), 5)
        for _ in range(20)
    ]
    hashes = [colour_phash(f) for f in frames]
    for f, h in zip(frames, hashes, strict=True):
        for quality in (60, 97):
            jpeg = cv2.imdecode(cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], 1)
            assert near_phashes([colour_phash(jpeg)], [h]) == [True]
        half = cv2.resize(f, (80, 60), interpolation=cv2.INTER_AREA)
        assert near_phashes([colour_phash(half)], [h]) == [True]
    # distinct frames are far apart, in blocks as one
    for i, h in enumerate(hashes):
        others = hashes[:i] + hashes[i + 1 :]
        assert near_phashes([h], others) == [False]
        assert near_phashes([h], others, bits=64) == [True]
    assert near_phashes(hashes, hashes) == [True] * len(hashes)
    assert near_phashes([], hashes) == [] and near_phashes(hashes[:2], []) == [False, False]
    assert colour_phash(np.full((8, 8, 3), 7, np.uint8)) is None  # one colour: says nothing
    assert PHASH_NEAR_BITS < 8
