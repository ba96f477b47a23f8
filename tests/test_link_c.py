"""The C link (link/c/td_link.c) is the Python link in C: the same frames, the same verdicts, the same statistics;
clean under AddressSanitizer and UBSan, and built for the Cortex-M4 without a C library."""

from __future__ import annotations

import functools
import importlib.util
import os
import random
import shutil
import struct
import subprocess
import zlib

import pytest

from tinydrive.errors import LinkError
from tinydrive.link import (CAMERA_EXPERT, CAMERA_SESSION_START, CAMERA_STUDENT, CAMERA_WHITE, CRC_CHECK,
                            MAX_ENCODED, REASONS, Command, ControllerStatus, Decoder, Encoder, Error, Heartbeat, Line,
                            ModelBegin, ModelChunk, Prediction, Sample, Status, encode, example_frames, examples)
from tinydrive.link.codec import HEADER, cobs_encode, crc32
from tinydrive.link.native import (C_DIR, VERDICT_EMPTY, CDecoder, CEncoder, TYPE_ORDER, c_crc32, c_encode,
                                   c_type_index, transcript)
from tinydrive.link.messages import MESSAGE_TYPES

STREAM = b"".join(frame for _, frame in example_frames())
HEARTBEAT = next(m for m in examples() if isinstance(m, Heartbeat))
IN_CI = os.environ.get("CI", "").lower() == "true"
HAVE_CROSS = shutil.which("arm-none-eabi-gcc") is not None and shutil.which("arm-none-eabi-size") is not None
needs_cross = pytest.mark.skipif(not HAVE_CROSS and not IN_CI,
                                 reason="needs gcc-arm-none-eabi (installed by .ci/run; required in CI)")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def _decoders():
    python, c = Decoder(), CDecoder()
    python.verdicts, c.verdicts = [], []
    return python, c


def test_the_c_decoder_decodes_every_worked_example_fed_byte_by_byte_or_in_random_chunks_as_python_does():
    rng = random.Random(21)
    for chunking in ("bytes", "random", "whole"):
        python, c = _decoders()
        if chunking == "bytes":
            cuts = list(range(len(STREAM) + 1))
        elif chunking == "random":
            cuts = sorted({0, len(STREAM), *(rng.randrange(len(STREAM)) for _ in range(40))})
        else:
            cuts = [0, len(STREAM)]
        frames = []
        for start, end in zip(cuts, cuts[1:]):
            frames += c.feed_frames(STREAM[start:end])
            python.feed(STREAM[start:end])
        assert [f.message for f in frames] == list(examples()), chunking
        assert [f.seq for f in frames] == list(range(len(examples())))
        assert c.stats == python.stats and c.stats.accepted == len(MESSAGE_TYPES) and c.stats.bytes == len(STREAM)
        assert c.verdicts == python.verdicts == [m.NAME for m in examples()]


def test_the_c_encoder_makes_the_python_frame_for_every_worked_example_and_numbers_frames_as_python_does():
    for seq, (message, frame) in enumerate(example_frames()):
        assert c_encode(message, seq) == frame, message.NAME
        assert c_encode(message, 65535 - seq) == encode(message, 65535 - seq)
    python, c = Encoder(), CEncoder()
    heartbeat = HEARTBEAT
    for _ in range(65537):  # 0, 1, ..., 65535, then 1 (0 only starts a sender)
        assert c.encode(heartbeat) == python.encode(heartbeat)
    assert c.seq == python.seq == 1


def test_the_c_encoder_makes_the_python_frames_at_the_cobs_block_edges_and_the_longest_frame():
    # runs of 253, 254 and 255 non-zero bytes, zeros at the ends, and a 244-byte chunk (the longest frame)
    for data in (bytes([7]) * 244, bytes(244), bytes([1]) * 240 + bytes(4), bytes(range(1, 245)),
                 bytes([0]) + bytes([9]) * 243, bytes([5]) * 230 + bytes(1) + bytes([5]) * 13):
        for seq in (0, 1, 256, 65535):
            message = ModelChunk(version=0x01010101, offset=0x02020202, chunk_crc=crc32(data), data=data)
            frame = encode(message, seq)
            assert c_encode(message, seq) == frame
            assert len(frame) <= MAX_ENCODED + 1
            assert CDecoder().feed(frame) == [message]


BAD = [
    Line(frame_id=1, camera=2, exposure_ms=1.0, pixels=bytes(143)),
    Line(frame_id=1, camera=0x42, exposure_ms=1.0, pixels=bytes(143)),  # a flag on a camera that is not one
    Line(frame_id=1, camera=0xA1, exposure_ms=1.0, pixels=bytes(143)),  # bit 5: no flag
    Line(frame_id=1, camera=0, exposure_ms=float("nan"), pixels=bytes(143)),
    Line(frame_id=1, camera=0, exposure_ms=1e39, pixels=bytes(143)),  # beyond binary32: infinite
    Line(frame_id=1, camera=0, exposure_ms=1.0, pixels=bytes(142)),
    Line(frame_id=-1, camera=0, exposure_ms=1.0, pixels=bytes(143)),
    Prediction(frame_id=1, model_version=1, state=7, logits=(0,) * 7),
    Prediction(frame_id=1, model_version=1, state=0, logits=(128,) + (0,) * 6),
    Command(frame_id=1, steering_deg=float("-inf"), speed_m_s=0.0, exposure_ms=1.0, aim_px=0.0, state=6,
            aim_known=0),
    Command(frame_id=1, steering_deg=0.0, speed_m_s=0.0, exposure_ms=1.0, aim_px=float("nan"), state=6, aim_known=1),
    Command(frame_id=1, steering_deg=0.0, speed_m_s=0.0, exposure_ms=1.0, aim_px=70.0, state=7, aim_known=1),
    Command(frame_id=1, steering_deg=0.0, speed_m_s=0.0, exposure_ms=1.0, aim_px=70.0, state=255, aim_known=1),
    Command(frame_id=1, steering_deg=0.0, speed_m_s=0.0, exposure_ms=1.0, aim_px=70.0, state=6, aim_known=2),
    Sample(frame_id=1, car=0, expert_state=3, student_state=3, truth=7, driver=0, exposure_ms=1.0,
           expert_exposure_ms=1.0, light_dn_per_ms=1.0, confidence=1.0, pixels=bytes(143)),
    Sample(frame_id=1, car=0, expert_state=3, student_state=3, truth=255, driver=2, exposure_ms=1.0,
           expert_exposure_ms=1.0, light_dn_per_ms=1.0, confidence=1.0, pixels=bytes(143)),
    ModelBegin(version=0, size=16, image_crc=0, chunk_bytes=16),
    ModelBegin(version=1, size=16, image_crc=0, chunk_bytes=245),
    ModelBegin(version=1, size=16, image_crc=0, chunk_bytes=0),
    ModelChunk(version=1, offset=0, chunk_crc=0, data=b""),
    ModelChunk(version=1, offset=0, chunk_crc=0, data=bytes(245)),
    Status(active_slot=2, update_state=0, active_version=1, other_version=0, lines=0, predictions=0, frames_ok=0,
           frames_rejected=0, updates=0, uptime_ms=0),
    ControllerStatus(lines=0, predictions=0, frames_lost=0, predictions_late=0, samples=0, relayed=0, uptime_ms=0,
                     frames_ok=0, rejected=(0,) * 9),  # a count per reason: ten, not nine
    ControllerStatus(lines=0, predictions=0, frames_lost=0, predictions_late=0, samples=0, relayed=0, uptime_ms=0,
                     frames_ok=0, rejected=(0,) * 11),
    ControllerStatus(lines=0, predictions=0, frames_lost=0, predictions_late=0, samples=0, relayed=0, uptime_ms=0,
                     frames_ok=0, rejected=(0,) * 9 + (2**32,)),
    ControllerStatus(lines=2**32, predictions=0, frames_lost=0, predictions_late=0, samples=0, relayed=0,
                     uptime_ms=0, frames_ok=0, rejected=(0,) * 10),
    Error(code=1, text="tab\there"),
    Error(code=1, text="x" * 65),
    Error(code=1, text="caf\u00e9"),
]


@pytest.mark.parametrize("message", BAD, ids=lambda m: m.NAME)
def test_the_c_encoder_refuses_what_the_python_encoder_refuses(message):
    with pytest.raises(LinkError):
        encode(message, 1)
    with pytest.raises(LinkError, match=message.NAME):
        c_encode(message, 1)


def test_a_line_camera_byte_is_camera_0_or_1_with_either_flag_and_both_sides_refuse_every_other_pattern():
    allowed = {camera | flags for camera in (CAMERA_EXPERT, CAMERA_STUDENT)
               for flags in (0, CAMERA_SESSION_START, CAMERA_WHITE, CAMERA_SESSION_START | CAMERA_WHITE)}
    assert sorted(allowed) == [0x00, 0x01, 0x40, 0x41, 0x80, 0x81, 0xC0, 0xC1]
    template = Line(frame_id=5, camera=0, exposure_ms=1.0, pixels=bytes(range(143))).payload()
    for camera in range(256):
        payload = template[:4] + bytes([camera]) + template[5:]
        python, c = _decoders()
        frame = _frame(1, Line.TYPE, 1, payload)
        python.feed(frame)
        c.feed(frame)
        assert python.verdicts == c.verdicts == (["LINE"] if camera in allowed else ["payload"]), hex(camera)
        line = Line(frame_id=5, camera=camera, exposure_ms=1.0, pixels=bytes(range(143)))
        if camera in allowed:
            assert c_encode(line, 1) == encode(line, 1)
        else:
            with pytest.raises(LinkError, match=f"LINE.camera = {camera}"):
                encode(line, 1)
            with pytest.raises(LinkError, match="LINE"):
                c_encode(line, 1)


def test_a_command_with_a_state_over_6_or_an_aim_known_other_than_0_1_is_refused_by_name():
    base = dict(frame_id=1, steering_deg=2.0, speed_m_s=1.0, exposure_ms=2.0, aim_px=70.5)
    for fields, match in (({"state": 7, "aim_known": 1}, "COMMAND.state = 7: expected 0-6"),
                          ({"state": 255, "aim_known": 1}, "COMMAND.state = 255: expected 0-6"),
                          ({"state": 3, "aim_known": 2}, r"COMMAND.aim_known = 2: expected one of \[0, 1\]")):
        with pytest.raises(LinkError, match=match):
            encode(Command(**base, **fields), 1)
    for state in range(7):
        for aim_known in (0, 1):
            command = Command(**base, state=state, aim_known=aim_known)
            assert CDecoder().feed(c_encode(command, 0)) == Decoder().feed(encode(command, 0)) == [command]


def test_a_controller_status_counts_each_refusal_reason_at_its_own_place_in_the_decoders_order_on_both_sides():
    assert len(REASONS) == 10 and ControllerStatus.ARRAYS == {"rejected": len(REASONS)}
    for i, reason in enumerate(REASONS):
        rejected = tuple(0xA0B0C0D0 + 1000 * i if j == i else 0 for j in range(len(REASONS)))
        status = ControllerStatus(lines=1, predictions=2, frames_lost=3, predictions_late=4, samples=5, relayed=6,
                                  uptime_ms=7, frames_ok=0xFFFFFFFF, rejected=rejected)
        payload = status.payload()
        assert len(payload) == 72
        assert struct.unpack_from("<I", payload, 32 + 4 * i)[0] == 0xA0B0C0D0 + 1000 * i, reason
        assert struct.unpack("<8I", payload[:32]) == (1, 2, 3, 4, 5, 6, 7, 0xFFFFFFFF)
        assert c_encode(status, 9) == encode(status, 9)
        assert CDecoder().feed(encode(status, 0)) == Decoder().feed(c_encode(status, 0)) == [status]
    for size in (71, 73, 0):  # a payload of another size is refused by both
        python, c = _decoders()
        frame = _frame(1, ControllerStatus.TYPE, 1, bytes(range(1, 1 + size)))
        python.feed(frame)
        c.feed(frame)
        assert python.verdicts == c.verdicts == ["payload"], size


def test_the_c_crc_is_crc32_iso_hdlc_with_the_catalogue_check_value():
    assert c_crc32(b"123456789") == CRC_CHECK == 0xCBF43926
    rng = random.Random(3)
    for n in (0, 1, 7, 255, 1000):
        data = rng.randbytes(n)
        assert c_crc32(data) == zlib.crc32(data)
        assert c_crc32(data[n // 2:], c_crc32(data[:n // 2])) == zlib.crc32(data)


def test_the_c_type_index_numbers_the_known_types_in_type_code_order_and_nothing_else():
    assert [c_type_index(code) for code in range(256)] == [
        TYPE_ORDER.index(MESSAGE_TYPES[code]) if code in MESSAGE_TYPES else -1 for code in range(256)]


# ---- corpora: random bytes, mutated frames, frames that pass the CRC but not what follows, oversized runs --------
def _frame(version: int, kind: int, seq: int, payload: bytes, length: int | None = None) -> bytes:
    body = HEADER.pack(version, kind, seq % 65536, (len(payload) if length is None else length) % 65536) + payload
    return cobs_encode(body + struct.pack("<I", crc32(body))) + b"\x00"


def _mutants(rng: random.Random, count: int) -> bytes:
    """A stream of ``count`` frames: intact, corrupted on the wire, and well-framed with a bad header or field."""
    out = bytearray()
    seq = 0
    for _ in range(count):
        message = rng.choice(examples())
        payload = message.payload()
        choice = rng.randrange(12)
        step = rng.choice((1, 1, 1, 2, 300))
        seq = (seq + step) % 65536 or 1
        if choice == 0:  # intact
            out += _frame(1, message.TYPE, seq, payload)
        elif choice == 1:  # bits flipped on the wire (a flip to 0x00 splits the frame)
            frame = bytearray(_frame(1, message.TYPE, seq, payload))
            for _ in range(rng.randrange(1, 4)):
                frame[rng.randrange(len(frame) - 1)] ^= 1 << rng.randrange(8)
            out += frame
        elif choice == 2:  # a byte inserted or deleted
            frame = bytearray(_frame(1, message.TYPE, seq, payload))
            at = rng.randrange(len(frame) - 1)
            if rng.random() < 0.5:
                del frame[at]
            else:
                frame.insert(at, rng.randrange(1, 256))
            out += frame
        elif choice == 3:  # truncated
            frame = _frame(1, message.TYPE, seq, payload)
            out += frame[:rng.randrange(len(frame) - 1)] + b"\x00"
        elif choice == 4:  # two frames with the delimiter between them lost
            out += _frame(1, message.TYPE, seq, payload)[:-1] + _frame(1, message.TYPE, seq + 1, payload)
        elif choice == 5:  # a payload byte changed under a good CRC: the field checks decide
            data = bytearray(payload or b"\x00")
            data[rng.randrange(len(data))] = rng.choice((0, 1, 2, 6, 7, 0x7F, 0x80, 0xFF, rng.randrange(256)))
            out += _frame(1, message.TYPE, seq, bytes(data))
        elif choice == 6:  # a payload longer or shorter than the type's, with a matching length field
            out += _frame(1, message.TYPE, seq, payload + rng.randbytes(rng.randrange(1, 8))
                          if rng.random() < 0.5 or not payload else payload[:-1])
        elif choice == 7:  # a wrong version, an unknown type, a length field that lies
            which = rng.randrange(3)
            out += _frame(rng.choice((0, 2, 255)) if which == 0 else 1,
                          rng.choice((0, 5, 0x15, 0x42, 0xFF)) if which == 1 else message.TYPE, seq, payload,
                          length=len(payload) + rng.choice((-1, 1, 300)) if which == 2 else None)
        elif choice == 8:  # a duplicate, a stale number, a restart
            back = rng.choice((0, 1, 5, 40000))
            out += _frame(1, message.TYPE, 0 if back == 40000 else (seq - back) % 65536, payload)
        elif choice == 9:  # random bytes, then a delimiter
            out += bytes(b or 1 for b in rng.randbytes(rng.randrange(0, 40))) + b"\x00"
        elif choice == 10:  # over the maximum frame length without a delimiter
            out += bytes(b or 1 for b in rng.randbytes(rng.randrange(MAX_ENCODED - 2, 3 * MAX_ENCODED))) + b"\x00"
        else:  # idle fill
            out += b"\x00" * rng.randrange(1, 3)
    return bytes(out)


CORPORA = ["examples", "random bytes", "random bytes, many delimiters", "mutated frames",
           "every payload byte at the field edges", "sequence numbers at the rules' edges",
           "no delimiter for 20000 bytes", "ends inside a frame"]


#: Byte values at the edges of the field ranges (states 0-6 and 255, 0/1 choices, printable 0x20-0x7E, 244 data
#: bytes, the top byte of an f32 whose exponent is then all ones, LINE.camera's flags on a camera and on none).
EDGES = (0, 1, 2, 6, 7, 0x1F, 0x20, 0x3F, 0x40, 0x41, 0x42, 0x7E, 0x7F, 0x80, 0x81, 0xC1, 0xC2, 0xF4, 0xF5, 0xFE,
         0xFF)


def _edges() -> bytes:
    """Every worked example with each payload byte set to each edge value, and each byte pair to an infinite or
    NaN f32's top bytes, under a good CRC and a growing sequence number: every field check is reached."""
    out = bytearray()
    seq = 0
    for message in examples():
        payload = message.payload()
        variants = [payload[:i] + bytes([v]) + payload[i + 1:] for i in range(len(payload)) for v in EDGES]
        variants += [payload[:i] + top + payload[i + 2:] for i in range(len(payload) - 1)
                     for top in (b"\x80\x7f", b"\xc0\xff", b"\x80\xff")]
        for variant in variants:
            seq = seq % 65535 + 1
            out += _frame(1, message.TYPE, seq, variant)
    return bytes(out)


def _sequences(rng: random.Random) -> bytes:
    """HEARTBEAT frames whose numbers step by the rules' edges (0, 1, half a cycle either side, a whole cycle
    less one) and cross the wrap from 65535 to 1, with restarts."""
    payload = HEARTBEAT.payload()
    out = bytearray()
    seq = 0
    for _ in range(3000):
        if rng.random() < 0.2:
            seq = rng.choice((65533, 65534, 65535))
        else:
            seq = (seq + rng.choice((0, 1, 2, 32766, 32767, 32768, 32769, 32770, 65534, 65535))) % 65536
        seq = 1 if seq == 0 and rng.random() < 0.9 else seq
        out += _frame(1, HEARTBEAT.TYPE, seq, payload)
    return bytes(out)


@functools.cache
def _corpora() -> dict[str, bytes]:
    rng = random.Random(2121)
    return {
        "examples": STREAM,
        "random bytes": rng.randbytes(100_000),
        "random bytes, many delimiters": bytes(b if b % 16 else 0 for b in rng.randbytes(50_000)),
        "mutated frames": _mutants(rng, 3000),
        "every payload byte at the field edges": _edges(),
        "sequence numbers at the rules' edges": _sequences(rng),
        "no delimiter for 20000 bytes": bytes(b or 1 for b in rng.randbytes(20_000)) + b"\x00" + STREAM,
        "ends inside a frame": STREAM + STREAM[:100],
    }


@pytest.fixture(scope="module")
def sanitized_checker(tmp_path_factory):
    """td_link_check.c with td_link.c, built with AddressSanitizer and UBSan (any finding aborts the run)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("needs gcc")
    out = tmp_path_factory.mktemp("link-check") / "td_link_check"
    result = subprocess.run([gcc, *STRICT, "-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                             "-fno-omit-frame-pointer", f"-I{C_DIR}", str(C_DIR / "td_link_check.c"),
                             str(C_DIR / "td_link.c"), "-o", str(out)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return out


@pytest.mark.parametrize("name", CORPORA)
def test_the_sanitized_c_decoder_prints_what_the_python_decoder_decides_on_every_corpus(name, sanitized_checker,
                                                                                      tmp_path):
    data = _corpora()[name]
    path = tmp_path / "stream.bin"
    path.write_bytes(data)
    run = subprocess.run([str(sanitized_checker), str(path)], capture_output=True, text=True,
                         env={**os.environ, "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0",
                              "UBSAN_OPTIONS": "print_stacktrace=1"})
    assert run.returncode == 0 and run.stderr == "", run.stderr[:2000]
    expected = transcript(data)
    assert run.stdout.splitlines() == expected.splitlines()
    if name == "mutated frames":  # the corpus reaches every verdict
        verdicts = {line.split()[1 if line.startswith(("seq=", "rejected")) else 0]
                    for line in expected.splitlines()[:-1]}
        assert verdicts >= {"too_long", "cobs", "short", "crc", "version", "length", "type", "payload",
                            "duplicate", "stale", "empty", *(m.NAME for m in examples())}


def test_the_sanitized_checker_reads_stdin_as_it_reads_a_file(sanitized_checker):
    run = subprocess.run([str(sanitized_checker)], input=STREAM, capture_output=True)
    assert run.returncode == 0 and run.stdout.decode() == transcript(STREAM)


# ---- the Cortex-M4 build ------------------------------------------------------------------------------------------
def _cross_compile(tmp_path, opt: str):
    from tinydrive.targets.firmware import CPU_FLAGS, cross_compiler

    obj = tmp_path / f"td_link{opt}.o"
    result = subprocess.run([cross_compiler(), *STRICT, *CPU_FLAGS, opt, "-ffreestanding", "-c",
                             str(C_DIR / "td_link.c"), "-o", str(obj)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return obj


@needs_cross
@pytest.mark.parametrize("opt", ["-Os", "-O2"])
def test_td_link_c_cross_compiles_for_the_cortex_m4_warning_free_with_no_c_library_and_no_static_ram(opt, tmp_path):
    obj = _cross_compile(tmp_path, opt)
    symbols = subprocess.run(["arm-none-eabi-nm", str(obj)], capture_output=True, text=True, check=True).stdout
    assert [line for line in symbols.splitlines() if " U " in line] == []  # not even a memset GCC made up
    size = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True, check=True).stdout
    text, data, bss = map(int, size.splitlines()[1].split()[:3])
    assert data == bss == 0  # every byte of state is in the caller's td_link_decoder
    assert text < 5000  # docs/link.md ("The C implementation") quotes the sizes


# ---- the cross-compiled decoder, run on an emulated Cortex-M4 ---------------------------------------------------
HAVE_UNICORN = importlib.util.find_spec("unicorn") is not None and importlib.util.find_spec("elftools") is not None
needs_emulator = pytest.mark.skipif((not HAVE_CROSS or not HAVE_UNICORN) and not IN_CI,
                                    reason="needs gcc-arm-none-eabi, unicorn and pyelftools (required in CI)")


def _emulated_decoder(tmp_path):
    """td_link_emu.c + td_link.c + the firmware's startup, built for the Cortex-M4; returns a function that runs
    a stream through it in unicorn and gives (verdict codes, digests, stats, instructions executed in main)."""
    import unicorn
    from unicorn import arm_const

    from tinydrive.link.native import decoder_stats
    from tinydrive.targets.cycles import CODE_BASE, board_emulator, read_elf
    from tinydrive.targets.firmware import C_DIR as FIRMWARE_C, CPU_FLAGS, cross_compiler

    cc, flags = cross_compiler(), [*CPU_FLAGS, "-Os", "-ffreestanding"]
    objects = []
    for source, strict in ((FIRMWARE_C / "startup.c", []), (C_DIR / "td_link_emu.c", STRICT),
                           (C_DIR / "td_link.c", STRICT)):
        objects.append(tmp_path / (source.stem + ".o"))
        subprocess.run([cc, "-std=c99", *strict, *flags, f"-I{C_DIR}", "-c", str(source), "-o", str(objects[-1])],
                       check=True, capture_output=True)
    elf_path = tmp_path / "td_link_emu.elf"
    subprocess.run([cc, *flags, "-nostdlib", "-T", str(FIRMWARE_C / "link.ld"), *map(str, objects), "-lgcc",
                    "-o", str(elf_path)], check=True, capture_output=True)
    elf = read_elf(elf_path)
    symbols = {name: (address, elf.sizes[name]) for name, address in elf.symbols.items()}

    def run(stream: bytes):
        uc = board_emulator(elf.segments)
        reset = struct.unpack("<I", bytes(uc.mem_read(CODE_BASE + 4, 4)))[0]
        main, exit_ = symbols["main"][0] & ~1, symbols["td_exit"][0] & ~1
        uc.emu_start(reset | 1, main)  # the startup: .data copied, .bss cleared
        address, capacity = symbols["td_emu_input"]
        assert len(stream) <= capacity
        uc.mem_write(address, stream)
        uc.mem_write(symbols["td_emu_length"][0], struct.pack("<I", len(stream)))
        executed = [0]
        uc.hook_add(unicorn.UC_HOOK_CODE, lambda *_: executed.__setitem__(0, executed[0] + 1))
        uc.emu_start(main | 1, exit_, count=2000 * len(stream) + 100_000)
        assert uc.reg_read(arm_const.UC_ARM_REG_PC) == exit_, "the decoder did not return"

        def read(name: str, size: int | None = None) -> bytes:
            return bytes(uc.mem_read(symbols[name][0], size or symbols[name][1]))

        frames = struct.unpack("<I", read("td_emu_frames"))[0]
        assert frames < symbols["td_emu_verdicts"][1]
        codes = list(read("td_emu_verdicts", frames))
        accepted = sum(1 for code in codes if code < VERDICT_EMPTY)
        digests = list(struct.unpack(f"<{accepted}I", read("td_emu_digests", 4 * accepted)))
        return codes, digests, decoder_stats(read("td_emu_decoder")), executed[0]

    return run


@needs_emulator
def test_the_cross_compiled_decoder_on_an_emulated_cortex_m4_gives_the_python_verdicts_messages_and_stats(tmp_path):
    from tinydrive.link.native import VERDICT_NAMES

    run = _emulated_decoder(tmp_path)
    code_of = {name: code for code, name in VERDICT_NAMES.items()}
    rng = random.Random(4)
    for stream in (STREAM, _mutants(rng, 400)[:60_000], _edges()[:60_000]):
        stream = stream[:stream.rindex(0) + 1]
        python = Decoder()
        python.verdicts = []
        frames = python.feed_frames(stream)
        codes, digests, stats, executed = run(stream)
        assert codes == [code_of[v] for v in python.verdicts]
        assert digests == [zlib.crc32(encode(f.message, f.seq)) for f in frames]  # the same messages
        assert stats == python.stats
        assert executed < 400 * len(stream)  # instructions per byte, frames checked and encoded again included
