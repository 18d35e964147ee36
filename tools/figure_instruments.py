"""The picture of instrument detection on a real frame: what `inputs.instrument_detection`
excludes when there is no tool mask (magenta), beside the frame itself.

Run: .venv/bin/python tools/figure_instruments.py SEQUENCE_DIR FRAME OUT.png
"""

import sys
from pathlib import Path

import cv2
import numpy as np

from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.tracking.instruments import InstrumentDetector


def main() -> None:
    sequence_dir, index, out = Path(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
    rgb = EndoNerfSequence(sequence_dir).frame(index).rgb
    excluded = InstrumentDetector().excluded(rgb)
    overlay = rgb.copy()
    overlay[excluded] = (0.35 * rgb[excluded] + 0.65 * np.array([255, 0, 255])).astype(np.uint8)
    cv2.imwrite(str(out), cv2.cvtColor(np.hstack([rgb, overlay]), cv2.COLOR_RGB2BGR))
    print(f'{out}: {excluded.mean():.3f} of the pixels excluded')


if __name__ == '__main__':
    main()
