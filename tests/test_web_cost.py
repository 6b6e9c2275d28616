"""evaluation.web_cost's instruction counts on a SPIR-V module written here word by word (no browser)."""

import pytest

from evaluation.web_cost import count_operations

pytestmark = pytest.mark.evaluation  # the evaluation package: one Blender version


def _instruction(opcode, *operands):
    return [((1 + len(operands)) << 16) | opcode, *operands]


def test_spirv_counts_are_by_opcode():
    """A module of known instructions (SPIR-V 1.6, 3.52): a header, OpImageFetch (95) and
    OpImageSampleImplicitLod (87), OpFAdd (129), OpFMul (133) and OpDot (148), OpExtInst (12), OpLoopMerge
    (246), OpBranchConditional (250), an OpName (5) counted as an instruction only.  Each instruction's
    length is its first word's high half: a reader stepping one word at a time would count operands as
    opcodes; one ignoring the lengths would misread OpName's string."""
    words = [0x07230203, 0x00010600, 0, 100, 0]
    words += _instruction(5, 1, 0x6E69616D, 0)  # OpName %1 "main": a string of two words
    words += _instruction(95, 2, 3, 4, 5) + _instruction(87, 2, 6, 7, 8)
    words += _instruction(129, 2, 9, 10, 11) + _instruction(133, 2, 12, 10, 11) + _instruction(148, 2, 13, 9, 12)
    words += _instruction(12, 2, 14, 1, 69, 13)  # GLSL.std.450 Normalize
    words += _instruction(246, 15, 16, 0) + _instruction(250, 17, 18, 19)
    source = "Paste the following SPIR-V binary ...\n\n" + ",".join(f"0x{w:08X}" for w in words)
    assert count_operations(source) == {"fetches": 2, "arithmetic": 3, "math_calls": 1, "loops": 1, "branches": 1,
                                        "instructions": 9}


def test_a_source_that_is_no_spirv_gives_none():
    assert count_operations("void main() { gl_FragColor = vec4(1.0); }") is None


def test_inlined_counts_take_each_call_of_a_function():
    """A module whose entry point (OpEntryPoint 15 naming %20) calls %30 twice (OpFunctionCall 57), and %30
    calls %40 once: %40 holds one OpImageFetch, %30 one OpFMul, main one OpFAdd.  Inlined, main's pixel does
    2 fetches and 2 + 1 arithmetic; statically the module holds 1 and 2.  The instructions inlined are the
    functions' own (OpFunction .. OpFunctionEnd, their calls and labels): a counter that ignored calls would
    give 1 fetch, one that counted a callee once however often it is called would give 1 too."""
    words = [0x07230203, 0x00010600, 0, 100, 0]
    words += _instruction(15, 4, 20, 0x6E69616D, 0)  # OpEntryPoint Fragment %20 "main"

    def function(result, body):
        return _instruction(54, 1, result, 0, 2) + _instruction(248, result + 1) + body + _instruction(253) + \
            _instruction(56)  # OpFunction, OpLabel, body, OpReturn, OpFunctionEnd

    words += function(40, _instruction(95, 3, 41, 5, 6))
    words += function(30, _instruction(133, 3, 31, 7, 8) + _instruction(57, 3, 32, 40))
    words += function(20, _instruction(57, 3, 21, 30) + _instruction(57, 3, 22, 30) + _instruction(129, 3, 23, 7, 8))
    source = ",".join(f"0x{w:08X}" for w in words)
    static = count_operations(source)
    inlined = count_operations(source, inlined=True)
    assert (static["fetches"], static["arithmetic"]) == (1, 2)
    assert (inlined["fetches"], inlined["arithmetic"]) == (2, 3)
    # own instructions: %40 5, %30 6 (with its call), main 7 (with its two calls); inlined main = 7 + 2 (6 + 5)
    assert inlined["instructions"] == 7 + 2 * (6 + 5), inlined
