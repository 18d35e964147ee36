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
from bags.reading import message_count, open_bag
from bags.recorder import ALL_SUBSCRIBED
from tadf_ros import contract
from tadf_ros.cli.commands import child_command
from tadf_ros.cli.common import parse_remap, parse_size, run_command
from tadf_ros.cli.progress import ProgressBar
from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig
from tadf_ros.errors import CommandError
from tadf_ros.reports.demo_report import write_report
from tadf_ros.reports.input_bag import InputBag
from tadf_ros.ros.dds import use_project_profile
from tadf_ros.ros.output_watch import count_messages

# A replay favours completeness over latency: reliable inputs and deeper queues.
REPLAY_PARAMETERS = [
    'qos.reliability:=reliable',
    'qos.depth:=30',
    'worker.queue_size:=30',
    'worker.max_wait_s:=0.0',
    'sync.queue_size:=30',
]
OUTPUT_TOPICS = [
    contract.TRACKING_DISPLACEMENT,
    contract.TRACKING_KEYPOINTS,
    contract.TRACKING_REFERENCE,
    contract.TRACKING_HEATMAP,
    contract.TRACKING_HEATMAP_COMPRESSED,
    contract.DEFORMATION_POINTS,
    contract.DEFORMATION_MESH,
]


def _input_bag(args: argparse.Namespace, out: Path) -> tuple[Path, Path | None]:
    """The bag to play and the EndoNeRF folder it came from (None when given a bag)."""
    source = args.input
    if source is not None and (source / 'metadata.yaml').exists():
        return source, None
    if source is None:
        source = out / 'sequence'
        if not (source / 'gt').is_dir():
            config = PhantomConfig(
                frames=args.frames, width=args.size[0], height=args.size[1], seed=args.seed
            )
            write_phantom(source, config, progress=ProgressBar('phantom'))
    elif not source.is_dir():
        raise CommandError(f'--input {source} is neither an EndoNeRF folder nor a bag')
    bag = out / 'input_bag'
    if not bag.exists():
        convert(source, bag, fps=args.fps, progress=ProgressBar('bag'))
    return bag, source


def _input_bag_topics(bag: Path, namespace: str, remap: list[str]) -> InputBag:
    """The bag with ``--remap OLD:=NEW`` (NEW relative to the namespace, or absolute); every
    OLD must be a topic of the bag."""
    mapping = {
        old: contract.in_namespace(namespace, new) for old, new in parse_remap(remap).items()
    }
    reader = open_bag(bag)
    try:
        topics = {connection.topic for connection in reader.connections}
    finally:
        reader.close()
    missing = sorted(set(mapping) - topics)
    if missing:
        raise CommandError(f'--remap: {bag} has no topic {", ".join(missing)}')
    return InputBag(bag, namespace, mapping)


def _count(bag: InputBag, topic: str) -> int | None:
    """Messages on the topic played as ``topic`` (None: the bag has none)."""
    return message_count(bag.path, bag.recorded_topic(topic))


def _bag_transports(bag: InputBag) -> dict[str, str]:
    """transport.* parameter -> the transport the bag holds its streams in (raw when both or
    neither are there)."""
    transports = {}
    for stream in ('image', 'mask', 'depth'):
        parameter = contract.TRANSPORT_PARAMETER[stream]
        present = [
            transport
            for transport in contract.TRANSPORTS[parameter]
            if _count(bag, contract.stream_topic(stream, transport)[0]) is not None
        ]
        transports[parameter] = present[0] if present else 'raw'
    return transports


def _stream_topic(stream: str, transports: dict[str, str]) -> str:
    transport = transports.get(contract.TRANSPORT_PARAMETER.get(stream, ''), 'raw')
    return contract.stream_topic(stream, transport)[0]


def _bag_frame_count(bag: InputBag, transports: dict[str, str]) -> int:
    image_topic = _stream_topic('image', transports)
    count = _count(bag, image_topic)
    if count is None:
        raise CommandError(f'{bag.path} has no {bag.recorded_topic(image_topic)}')
    return count


def _node_inputs(
    bag: InputBag, transports: dict[str, str], deformation_parameters: list[str]
) -> dict[str, int]:
    """The node input topics the bag holds (by the names they are played as), with how many
    of the two nodes subscribe to each (the player waits for that many subscribers)."""
    stereo = 'depth_source:=stereo' in deformation_parameters
    streams = {'image': 2, 'camera_info': 2, 'mask': 2}
    streams.update({'right_image': 1, 'right_camera_info': 1} if stereo else {'depth': 1})
    if 'camera_pose.enabled:=true' in deformation_parameters:
        streams['camera_pose'] = 1
    named = {_stream_topic(stream, transports): count for stream, count in streams.items()}
    return {
        contract.in_namespace(bag.namespace, topic): count
        for topic, count in named.items()
        if _count(bag, topic) is not None
    }


def _wait_for_line(log: Path, text: str, process: subprocess.Popen, timeout_s: float) -> None:
    """Wait until ``process`` wrote ``text`` into ``log``."""
    deadline = time.monotonic() + timeout_s
    while text not in log.read_text(errors='replace'):
        if process.poll() is not None or time.monotonic() > deadline:
            raise CommandError(
                f'{log.stem} did not report "{text}" within {timeout_s:.0f} s (see logs/{log.name})'
            )
        time.sleep(0.1)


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
    bag_path, sequence = _input_bag(args, out)
    bag = _input_bag_topics(bag_path, args.namespace, args.remap)
    transports = _bag_transports(bag)
    frames = _bag_frame_count(bag, transports)
    node_parameters = list(REPLAY_PARAMETERS) + [
        f'{parameter}:={transport}'
        for parameter, transport in transports.items()
        if transport != 'raw'
    ]
    if _count(bag, _stream_topic('mask', transports)) is None:
        print(
            f'{bag.path} has no mask topic: the nodes run with inputs.use_mask false and find '
            'instruments by colour',
            flush=True,
        )
        node_parameters.append('inputs.use_mask:=false')
    processes = _Processes(out / 'logs')
    outputs = out / 'outputs'
    if outputs.exists():
        raise CommandError(f'{outputs} exists already: give a new --out')
    checkpoint = out / 'checkpoint.pt'
    try:
        bringup = processes.start(
            'bringup',
            [
                *child_command('tadf-bringup'),
                '--namespace',
                args.namespace,
                *[
                    item
                    for p in node_parameters
                    for item in ('--tracker-param', p, '--deformation-param', p)
                ],
                '--deformation-param',
                f'checkpoint.save_path:={checkpoint}',
                *[item for p in args.tracker_param for item in ('--tracker-param', p)],
                *[item for p in args.deformation_param for item in ('--deformation-param', p)],
            ],
        )
        recorder = processes.start(
            'record',
            [
                *child_command('tadf-record'),
                str(outputs),
                *[contract.in_namespace(args.namespace, t) for t in OUTPUT_TOPICS],
                '/diagnostics',
            ],
        )
        _wait_for_line(out / 'logs' / 'record.log', ALL_SUBSCRIBED, recorder, timeout_s=60)
        inputs = _node_inputs(bag, transports, args.deformation_param)
        recorded = {bag.recorded_topic(topic): topic for topic in inputs}
        renamed = [f'{old}:={new}' for old, new in recorded.items() if old != new]
        player = processes.start(
            'play',
            [
                *child_command('tadf-play'),
                str(bag.path),
                '--rate',
                str(args.rate),
                '--topics',
                *recorded,
                *(['--remap', *renamed] if renamed else []),
                '--wait-for-subscribers',
                '60',
                '--delay',
                '2',
                '--subscribers',
                *[f'{topic}:={count}' for topic, count in inputs.items()],
            ],
        )
        topic = contract.in_namespace(args.namespace, contract.DEFORMATION_POINTS)
        published = count_messages(
            topic,
            'sensor_msgs/msg/PointCloud2',
            frames,
            20.0,
            [player],
            [(recorder, 'tadf-record stopped early (see logs/record.log)')],
            ProgressBar('frames'),
        )
        try:
            played = player.wait(timeout=60)
        except subprocess.TimeoutExpired:
            played = processes.stop(player)
        if played != 0:
            raise CommandError(f'tadf-play failed with status {played} (see logs/play.log)')
        if args.train_after > 0:
            print(
                f'{published}/{frames} frames published; training {args.train_after:g} s '
                'more before the checkpoint',
                flush=True,
            )
            time.sleep(args.train_after)
        processes.stop(bringup)
        time.sleep(1.0)
        processes.stop(recorder)
    finally:
        processes.stop_all()
    report = write_report(out, bag, sequence, checkpoint, args.rate)
    print(json.dumps(report['summary'], indent=2))
    return out / 'report.md'


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-demo',
        description='The main job: replay a surgery (by default a generated '
        'phantom with ground truth) through the tracker and deformation nodes, record every '
        'output, export deformation.npz and write report.md.',
    )
    parser.add_argument(
        '--input', type=Path, help='EndoNeRF-format folder or rosbag2 (default: generate a phantom)'
    )
    parser.add_argument(
        '--out', type=Path, default=Path('out/demo'), help='output folder (default out/demo)'
    )
    parser.add_argument('--frames', type=int, default=60, help='phantom frames (default 60)')
    parser.add_argument(
        '--size', type=parse_size, default=(640, 512), help='phantom size WxH (default 640x512)'
    )
    parser.add_argument('--seed', type=int, default=0, help='phantom seed (default 0)')
    parser.add_argument('--fps', type=float, default=15.0, help='bag frame rate (default 15)')
    parser.add_argument('--rate', type=float, default=1.0, help='playback rate (default 1)')
    parser.add_argument(
        '--train-after',
        type=float,
        default=60.0,
        help='seconds the model trains on after the bag ends, before the '
        'checkpoint is saved and scored offline (default 60)',
    )
    parser.add_argument(
        '--namespace',
        default=contract.DEFAULT_NAMESPACE,
        help=f'namespace of the nodes (default {contract.DEFAULT_NAMESPACE})',
    )
    parser.add_argument(
        '--remap',
        action='extend',
        nargs='+',
        default=[],
        metavar='OLD:=NEW',
        help="play the bag's topic OLD as NEW (relative to the namespace, or absolute): a "
        "recording's own names onto the nodes' inputs, e.g. "
        '/dvrk/left/image_raw/compressed:=left/image_rect/compressed',
    )
    for node in ('tracker', 'deformation'):
        parser.add_argument(
            f'--{node}-param',
            action='append',
            default=[],
            metavar='NAME:=VALUE',
            help=f'override a {node} node parameter',
        )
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
