"""`tadf-demo`: the main job, end to end through the real nodes.

phantom (or an EndoNeRF folder, or a bag) -> input bag -> tadf-bringup (tracker and deformation
nodes as separate processes) <- tadf-play; tadf-record keeps every output topic; then
deformation.npz (causal: each frame's estimate as it was published) and report.md.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from bags.from_endonerf import convert
from bags.reading import message_count
from tadf_ros import contract
from tadf_ros.cli.commands import child_command
from tadf_ros.cli.common import parse_size, run_command
from tadf_ros.cli.demo_report import write_report
from tadf_ros.cli.progress import ProgressBar
from tadf_ros.data.phantom import PhantomConfig, write_phantom
from tadf_ros.errors import CommandError
from tadf_ros.ros.dds import use_project_profile
from tadf_ros.ros.output_watch import count_messages

# A replay favours completeness over latency: reliable inputs and deeper queues.
REPLAY_PARAMETERS = ['qos.reliability:=reliable', 'qos.depth:=30', 'worker.queue_size:=30',
                     'sync.queue_size:=30']
OUTPUT_TOPICS = [contract.TRACKING_DISPLACEMENT, contract.TRACKING_KEYPOINTS,
                 contract.TRACKING_HEATMAP, contract.TRACKING_HEATMAP_COMPRESSED,
                 contract.DEFORMATION_POINTS, contract.DEFORMATION_MESH]


def _input_bag(args: argparse.Namespace, out: Path) -> tuple[Path, Path | None]:
    """The bag to play and the EndoNeRF folder it came from (None when given a bag)."""
    source = args.input
    if source is not None and (source / 'metadata.yaml').exists():
        return source, None
    if source is None:
        source = out / 'sequence'
        if not (source / 'gt').is_dir():
            config = PhantomConfig(frames=args.frames, width=args.size[0], height=args.size[1],
                                   seed=args.seed)
            write_phantom(source, config, progress=ProgressBar('phantom'))
    elif not source.is_dir():
        raise CommandError(f'--input {source} is neither an EndoNeRF folder nor a bag')
    bag = out / 'input_bag'
    if not bag.exists():
        convert(source, bag, fps=args.fps, progress=ProgressBar('bag'))
    return bag, source


def _bag_frame_count(bag: Path, namespace: str) -> int:
    image_topic = contract.in_namespace(namespace, contract.LEFT_IMAGE)
    count = message_count(bag, image_topic)
    if count is None:
        raise CommandError(f'{bag} has no {image_topic}')
    return count


def _node_inputs(bag: Path, namespace: str, deformation_parameters: list[str]) -> list[str]:
    """The bag's topics the nodes subscribe to (the player waits for a subscriber on each)."""
    stereo = 'depth_source:=stereo' in deformation_parameters
    topics = [contract.LEFT_IMAGE, contract.LEFT_CAMERA_INFO, contract.MASK_IMAGE]
    topics += ([contract.RIGHT_IMAGE, contract.RIGHT_CAMERA_INFO] if stereo
               else [contract.DEPTH_IMAGE])
    named = [contract.in_namespace(namespace, topic) for topic in topics]
    return [topic for topic in named if message_count(bag, topic) is not None]


class _Processes:
    def __init__(self, logs: Path) -> None:
        self.logs = logs
        logs.mkdir(parents=True, exist_ok=True)
        self.running: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, command: list[str]) -> subprocess.Popen:
        log = (self.logs / f'{name}.log').open('w')
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
        self.running.append((name, process))
        return process

    def stop(self, process: subprocess.Popen, timeout: float = 120) -> int:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
        try:
            return process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            return process.wait()

    def stop_all(self) -> None:
        for _, process in reversed(self.running):
            self.stop(process, timeout=30)


def run_demo(args: argparse.Namespace) -> Path:
    use_project_profile()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    bag, sequence = _input_bag(args, out)
    frames = _bag_frame_count(bag, args.namespace)
    node_parameters = list(REPLAY_PARAMETERS)
    if message_count(bag, contract.in_namespace(args.namespace, contract.MASK_IMAGE)) is None:
        print(f'{bag} has no mask topic: the nodes run with inputs.use_mask false and find '
              'instruments by colour', flush=True)
        node_parameters.append('inputs.use_mask:=false')
    processes = _Processes(out / 'logs')
    outputs = out / 'outputs'
    if outputs.exists():
        raise CommandError(f'{outputs} exists already: give a new --out')
    checkpoint = out / 'checkpoint.pt'
    try:
        bringup = processes.start('bringup', [
            *child_command('tadf-bringup'), '--namespace', args.namespace,
            *[item for p in node_parameters for item in ('--tracker-param', p,
                                                          '--deformation-param', p)],
            '--deformation-param', f'checkpoint.save_path:={checkpoint}',
            *[item for p in args.deformation_param for item in ('--deformation-param', p)]])
        recorder = processes.start('record', [
            *child_command('tadf-record'), str(outputs), *[
                contract.in_namespace(args.namespace, t) for t in OUTPUT_TOPICS], '/diagnostics'])
        player = processes.start('play', [
            *child_command('tadf-play'), str(bag), '--rate', str(args.rate),
            '--topics', *_node_inputs(bag, args.namespace, args.deformation_param),
            '--wait-for-subscribers', '60', '--delay', '2'])
        topic = contract.in_namespace(args.namespace, contract.DEFORMATION_POINTS)
        published = count_messages(topic, 'sensor_msgs/msg/PointCloud2', frames, 20.0,
                                   [player], [(recorder, 'tadf-record stopped early (see '
                                               'logs/record.log)')], ProgressBar('frames'))
        try:
            played = player.wait(timeout=60)
        except subprocess.TimeoutExpired:
            played = processes.stop(player)
        if played != 0:
            raise CommandError(f'tadf-play failed with status {played} (see logs/play.log)')
        if args.train_after > 0:
            print(f'{published}/{frames} frames published; training {args.train_after:g} s '
                  'more before the checkpoint', flush=True)
            time.sleep(args.train_after)
        processes.stop(bringup)
        time.sleep(1.0)
        processes.stop(recorder)
    finally:
        processes.stop_all()
    report = write_report(out, bag, sequence, args.namespace, checkpoint)
    print(json.dumps(report['summary'], indent=2))
    return out / 'report.md'


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-demo', description='The main job: replay a surgery (by default a generated '
        'phantom with ground truth) through the tracker and deformation nodes, record every '
        'output, export deformation.npz and write report.md.')
    parser.add_argument('--input', type=Path, help='EndoNeRF-format folder or rosbag2 '
                        '(default: generate a phantom)')
    parser.add_argument('--out', type=Path, default=Path('out/demo'),
                        help='output folder (default out/demo)')
    parser.add_argument('--frames', type=int, default=60, help='phantom frames (default 60)')
    parser.add_argument('--size', type=parse_size, default=(640, 512),
                        help='phantom size WxH (default 640x512)')
    parser.add_argument('--seed', type=int, default=0, help='phantom seed (default 0)')
    parser.add_argument('--fps', type=float, default=15.0, help='bag frame rate (default 15)')
    parser.add_argument('--rate', type=float, default=1.0, help='playback rate (default 1)')
    parser.add_argument('--train-after', type=float, default=60.0,
                        help='seconds the model trains on after the bag ends, before the '
                        'checkpoint is saved and scored offline (default 60)')
    parser.add_argument('--namespace', default=contract.DEFAULT_NAMESPACE,
                        help=f'namespace of the nodes (default {contract.DEFAULT_NAMESPACE})')
    parser.add_argument('--deformation-param', action='append', default=[],
                        metavar='NAME:=VALUE', help='override a deformation node parameter')
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.rate <= 0:
        raise CommandError(f'--rate must be positive, got {args.rate}')
    print(run_demo(args))
    return 0


def main() -> None:
    sys.exit(run_command(_main))


if __name__ == '__main__':
    main()
