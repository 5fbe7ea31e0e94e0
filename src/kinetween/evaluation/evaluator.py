"""The fixed feature extractor for FID / Diversity / Multimodality: a 256-d motion embedding (Adewole et al. 2024
use a motion autoencoder's embedding, following Guo et al. 2020), trained so that it sees dynamics.

Input. A window of T frames of canonical features (canonical at frame 0) is turned into what motion looks like,
per frame: the joint positions of the trajectory joint's subtree relative to the trajectory joint's ground point
(J x 3), every joint's velocity (J x 3, cm/s, canonical frame), the trajectory joint's ground position (x, z) and
a 1/0 channel marking real frames (padding repeats the last real frame and is zeroed). The first three are
normalised with statistics of the training windows stored in the weights.

Network. A 1D-convolutional encoder (two convolutions, two stride-2 stages, flatten, linear) gives the embedding;
two heads train it: a mirrored decoder reconstructs the input from the embedding (keeps the content: pose, path,
speed), and a linear classifier on the embedding tells real windows from corruptions of them (interpolation and
zero-velocity from random key frames, smooth time warps, per-frame jitter, temporal smoothing), so that the
dynamics that make motion look real move the embedding. Only the encoder is used for evaluation.

The evaluator is saved as a folder:

    config.json            format, architecture, data conventions (skeleton, layout, stats, fps, window),
                           training summary and validation errors (reconstruction, classification)
    evaluator.safetensors  weights (with the input statistics)

One module per part, every name importable from here:

    evaluator_net.py          EvaluatorConfig, motion_input, MotionEvaluatorNet
    evaluator_corruptions.py  corrupt, CORRUPTIONS, CLASSES
    evaluator_folder.py       save_evaluator, load_evaluator, Evaluator (a loaded one), the folder's format
    evaluator_training.py     train_evaluator
"""

from kinetween.evaluation.evaluator_corruptions import CLASSES, CORRUPTIONS, corrupt  # noqa: F401
from kinetween.evaluation.evaluator_folder import (FORMAT_NAME, FORMAT_VERSION, Evaluator,  # noqa: F401
                                                   load_evaluator, save_evaluator)
from kinetween.evaluation.evaluator_net import EvaluatorConfig, MotionEvaluatorNet, motion_input  # noqa: F401
from kinetween.evaluation.evaluator_training import train_evaluator

__all__ = ["EvaluatorConfig", "Evaluator", "train_evaluator", "load_evaluator", "save_evaluator", "motion_input",
           "corrupt", "CLASSES"]
