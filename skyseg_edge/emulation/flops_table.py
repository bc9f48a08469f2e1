"""Stored FLOP counts (2 per multiply-add) of one forward pass at batch 1, by model and (H, W).

Produced by `python -m bench flops` (skyseg_edge.models.count_flops,
23 classes); regenerate with that command, do not edit by hand.
"""

NUM_CLASSES = 23

FLOPS: dict[str, dict[tuple[int, int], int]] = {
    "segformer-b0": {
        (200, 300): 3_285_254_272,
        (300, 400): 6_707_317_504,
        (400, 600): 14_178_170_368,
        (600, 800): 31_809_792_000,
        (800, 1200): 77_550_451_200,
    },
    "segformer-b1": {
        (200, 300): 6_516_739_328,
        (300, 400): 13_183_520_256,
        (400, 600): 27_787_828_224,
        (600, 800): 62_378_700_800,
        (800, 1200): 152_495_846_400,
    },
    "segformer-b2": {
        (200, 300): 26_816_382_208,
        (300, 400): 53_900_013_056,
        (400, 600): 110_613_783_552,
        (600, 800): 234_234_009_600,
        (800, 1200): 519_730_560_000,
    },
    "deeplabv3plus-mobilenetv2": {
        (200, 300): 12_158_838_912,
        (300, 400): 24_152_461_440,
        (400, 600): 48_300_751_040,
        (600, 800): 96_601_338_240,
        (800, 1200): 192_768_163_840,
    },
}
