"""tinydrive: tiny CNNs that drive a line-scan mini-vehicle robustly.

Boxes of the data flow, one sub-package each (upstream first):

- ``data``: the published recordings' layout, reading and writing datasets;
- ``sim``: the track world and its two cameras;
- ``expert``: the CVA and its auto-exposure;
- ``nets``: the VNN family and LeNet5;
- ``train``: training from scratch and evaluation;
- ``quant``: int8 models and their integer reference engine;
- ``deploy``: C, .tflite and .onnx exports, and the generated C compiled for this machine;
- ``car``: the cars driving the world (``drive``, the drivers, ``stream``, ``generate``
  datasets from sessions, ``env`` the gymnasium environment, ``testdrive``);
- ``loop``: the imitation loop (``imitation``, ``schedule``, ``rules``, ``store``, ``wheel``)
  and its ``replay`` on the published recordings;
- ``targets``: the microcontrollers (Cortex-M4 firmware on an emulated board, cycles, latency,
  energy, memory; the paper's Fig. 4);
- ``report``: documents and figures rendered from results;
- ``jobs``: the pipelines (``demo``, ``reproduce``, ``sweep``);
- ``cli``: the ``tinydrive`` command, which only parses arguments, calls one of them and prints.

Shared helpers every box may use: ``errors``, ``states``, ``paths``, ``storage``,
``validate``, ``progress``, ``native``.

``import tinydrive`` registers the gymnasium environment
``tinydrive/Track-v0`` (:class:`tinydrive.car.env.TrackEnv`), like other
gymnasium plugins; the environment's module loads only when it is made.
"""

from importlib.metadata import PackageNotFoundError, version

from tinydrive.states import LINE_WIDTH, NUM_STATES, STATES

try:
    __version__ = version("tinydrive")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+unknown"

#: The gymnasium environments tinydrive registers: id -> entry point.
GYM_ENVIRONMENTS = {"tinydrive/Track-v0": "tinydrive.car.env:TrackEnv"}


def _register_environments() -> None:
    import gymnasium

    for env_id, entry_point in GYM_ENVIRONMENTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)


_register_environments()

__all__ = ["GYM_ENVIRONMENTS", "LINE_WIDTH", "NUM_STATES", "STATES", "__version__"]
