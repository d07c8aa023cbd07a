"""``gwnav viz``: a Foxglove WebSocket server showing the live graph (argparse here; rclpy and foxglove when run)."""
from __future__ import annotations

import argparse
import sys
from importlib import resources

EXIT_USAGE = 2


def layout_path() -> str:
    """Where the shipped Foxglove layout lies (package data)."""
    return str(resources.files('guidewire_bringup') / 'config' / 'foxglove_layout.json')


def register_viz(subparsers) -> None:
    viz = subparsers.add_parser(
        'viz', help='Foxglove WebSocket server bridging the live graph',
        description='Serve the fluoroscopy image, the wire shape, the centerlines, the target and the episode status '
                    'to Foxglove (Open connection -> Foxglove WebSocket -> ws://HOST:PORT). Import the layout '
                    'printed at start-up (config/foxglove_layout.json); it works for recorded bags too.')
    viz.add_argument('--host', default='127.0.0.1', help='address to bind (default 127.0.0.1; 0.0.0.0 for all)')
    viz.add_argument('--port', type=int, default=8765, help='TCP port (default 8765)')
    viz.set_defaults(func=run_viz)


def run_viz(args: argparse.Namespace) -> int:
    import foxglove
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from .ros.viz_bridge import VizBridge, VizConfig
    try:
        config = VizConfig(host=args.host, port=args.port)
    except ValueError as exc:
        print(f'gwnav: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    try:
        server = foxglove.start_server(name='gwnav', host=config.host, port=config.port)
    except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types (port in use, bad host)
        print(f'gwnav: error: cannot start the Foxglove server on {config.host}:{config.port}: {exc}',
              file=sys.stderr)
        return EXIT_USAGE
    rclpy.init()
    node = None
    try:
        node = VizBridge()
        print(f'gwnav viz: Foxglove WebSocket server on ws://{config.host}:{server.port} '
              f'(layout: {layout_path()})', file=sys.stderr, flush=True)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        server.stop()
    return 0
