"""Recording: `tadf-record` of the four input topics of a 640 x 512 stream at 15 Hz for
--seconds, counted against what was published.

The stream is a phantom bag played in a loop by `tadf-play` (reliable, keep last 10, as the
converter records it); the player says how many messages it published, the recorded bag's
metadata how many it holds. The recorded bag is deleted afterwards unless --keep.

Run: .venv/bin/python bench/bench_record.py [--seconds 600] [--out DIR]
"""

from __future__ import annotations

import argparse
import re
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from node_processes import BIN, INPUTS, rss_mb


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--seconds', type=float, default=600.0)
    parser.add_argument('--frames', type=int, default=60)
    parser.add_argument(
        '--out',
        type=Path,
        default=None,
        help='folder of the recorded bag (default: a temporary one)',
    )
    parser.add_argument('--keep', action='store_true', help='keep the recorded bag')
    args = parser.parse_args()
    from bags.from_endonerf import convert
    from bags.reading import message_count
    from tadf_ros.data.phantom import write_phantom
    from tadf_ros.data.phantom_scene import PhantomConfig

    folder = Path(tempfile.mkdtemp())
    source = folder / 'source'
    convert(write_phantom(folder / 'seq', PhantomConfig(frames=args.frames)), source)
    recorded = (args.out or folder) / 'recorded'
    recorder = subprocess.Popen(
        [str(BIN / 'tadf-record'), str(recorded), *INPUTS],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    player = subprocess.Popen(
        [
            str(BIN / 'tadf-play'),
            str(source),
            '--loop',
            '--topics',
            *INPUTS,
            '--wait-for-subscribers',
            '60',
            '--delay',
            '1',
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    peak_rss = 0.0
    try:
        started = time.monotonic()
        while time.monotonic() - started < args.seconds + 1 and player.poll() is None:
            time.sleep(5)
            peak_rss = max(peak_rss, rss_mb(recorder.pid))
        player.send_signal(signal.SIGINT)
        played = player.communicate(timeout=60)[0]
        time.sleep(2)
        recorder.send_signal(signal.SIGINT)
        recorder_output = recorder.communicate(timeout=300)[0]
        published = int(re.search(r'published (\d+) messages', played).group(1))
        counts = {topic: message_count(recorded, topic) or 0 for topic in INPUTS}
        size = sum(f.stat().st_size for f in recorded.iterdir())
    finally:
        for process in (player, recorder):
            if process.poll() is None:
                process.kill()
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)
            shutil.rmtree(recorded, ignore_errors=True)
    total = sum(counts.values())
    print(f'{args.seconds / 60:.0f} min of 640 x 512 at 15 Hz, four topics ({", ".join(INPUTS)})\n')
    print(
        '| published | recorded | lost | bag size | write rate | recorder peak RSS |\n'
        '|---|---|---|---|---|---|'
    )
    print(
        f'| {published} | {total} | {published - total} | {size / 1e9:.1f} GB | '
        f'{size / 1e6 / args.seconds:.0f} MB/s | {peak_rss:.0f} MB |'
    )
    print('\nper topic in the bag: ' + ', '.join(f'{t} {c}' for t, c in counts.items()))
    print(f'tadf-record says: {" / ".join(recorder_output.strip().splitlines()[1:])}')


if __name__ == '__main__':
    main()
