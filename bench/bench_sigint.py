"""Ctrl-C, again and again: a node started with its defaults and stopped with SIGINT to its
process group (as a terminal's Ctrl-C: the deformation node's trainer process gets it too) at a
random moment of its first seconds (importing, configuring, spinning idle), --runs times in a
row, with --load busy processes beside it; prints how many exits were not 0, each one's
status and the last lines it printed, and how many printed a traceback.

Run: .venv/bin/python bench/bench_sigint.py [--node tadf-tracker] [--runs 50] [--load 2]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import random
import signal
import subprocess
import time

from node_processes import BIN, NODES


def _busy() -> None:
    while True:
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--node', choices=NODES, default='tadf-tracker')
    parser.add_argument('--runs', type=int, default=50)
    parser.add_argument('--load', type=int, default=2, help='busy processes beside the node')
    parser.add_argument('--longest-s', type=float, default=6.0, help='latest SIGINT after start')
    parser.add_argument('--seed', type=int, default=0)
    options = parser.parse_args()
    draw = random.Random(options.seed)
    load = [multiprocessing.Process(target=_busy, daemon=True) for _ in range(options.load)]
    for process in load:
        process.start()
    failures, tracebacks = [], 0
    try:
        for run in range(options.runs):
            process = subprocess.Popen(
                [str(BIN / options.node)],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,
            )
            time.sleep(draw.uniform(0.2, options.longest_s))
            os.killpg(process.pid, signal.SIGINT)
            try:
                output, _ = process.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                process.kill()
                output, _ = process.communicate()
                output += '\n(killed: no exit within 60 s of SIGINT)'
            if 'Traceback' in output:
                tracebacks += 1
                lines = output.splitlines()
                start = max(i for i, line in enumerate(lines) if 'Traceback' in line)
                print(
                    f'run {run} (exit {process.returncode}) printed:',
                    *lines[start:][-8:],
                    sep='\n  ',
                )
            if process.returncode != 0:
                failures.append((run, process.returncode, output.strip().splitlines()[-5:]))
    finally:
        for process in load:
            process.kill()
    print(
        f'{options.node}: {options.runs} starts stopped with SIGINT, beside {options.load} busy '
        f'processes: {len(failures)} exited non-zero, {tracebacks} printed a traceback'
    )
    for run, status, tail in failures:
        print(f'  run {run}: exit {status}')
        for line in tail:
            print(f'    {line}')


if __name__ == '__main__':
    main()
