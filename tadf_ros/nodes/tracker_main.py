"""`tadf-tracker`: the tracker node as a console script (and `python -m`); SIGINT is quiet
from the first line on, before the node's modules are imported."""

from tadf_ros.ros.node_main import quiet_until_spinning


def main() -> None:
    quiet_until_spinning()
    from tadf_ros.nodes.tracker_node import main as run_node

    run_node()


if __name__ == '__main__':
    main()
