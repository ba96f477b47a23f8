"""tinydrive: tiny CNNs that drive a line-scan mini-vehicle robustly.

Boxes of the data flow, one sub-package each (upstream first): ``data``
(published recordings, sample store I/O), ``sim`` (the track world and its
two cameras), ``expert`` (the CVA and its auto-exposure), ``nets`` (the VNN
family and LeNet5), ``train`` (training and evaluation), ``quant`` (int8
models and their integer engine), ``deploy`` (C, .tflite, .onnx), ``loop``
(the expert at the wheel, dataset generation, the gymnasium environment),
``report`` (figures). The CLI (``tinydrive``) only parses arguments and calls
them.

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
