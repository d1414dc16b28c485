"""Registers the seven ELLSA tasks and the CALVIN chain with ``sa_moe.registry``."""

from __future__ import annotations

from sa_moe.registry import hookimpl

BUILTIN_TASKS: dict[str, tuple[str, str]] = {
    "asr": ("sa_moe.tasks.speech:ASR", "speech-only: transcribe one utterance"),
    "spoken_qa": ("sa_moe.tasks.speech:SpokenQA", "speech-only: answer a spoken question"),
    "speech_manipulation": (
        "sa_moe.tasks.manipulation:SpeechManipulation",
        "act on a spoken instruction once it has ended",
    ),
    "speaking_while_acting": (
        "sa_moe.tasks.manipulation:SpeakingWhileActing",
        "answer a question 2-8 s into the motion without stopping",
    ),
    "context_vqa": (
        "sa_moe.tasks.manipulation:ContextVQA",
        "answer a progress question whose answer changes with the task's stage",
    ),
    "defective_instruction": (
        "sa_moe.tasks.manipulation:DefectiveInstruction",
        "reject an infeasible instruction (4 kinds) with a reason, no motion",
    ),
    "barge_in": (
        "sa_moe.tasks.manipulation:BargeIn",
        "stop and say 'Action Cancelled' on an interruptive command",
    ),
    "calvin_chain": (
        "sa_moe.tasks.manipulation:CalvinChain",
        "five chained spoken instructions on the playtable",
    ),
}


@hookimpl
def sa_moe_register_tasks(register) -> None:
    """The built-in tasks (lazy targets)."""
    for name, (target, description) in BUILTIN_TASKS.items():
        register(name, target, description=description)
