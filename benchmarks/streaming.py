"""Streaming cost per 1 s block: incremental decoding over the unified KV cache vs re-prefill.

A 60-block session on a 2-expert model with the 1 s layout's token budget per block:
``<bos> 5 speech embeddings <eos> <boi> 64 <eoi> <boi> 64 <eoi> <bot> 10 text <eot> <boa> 30 <eoa>``.
Three backends, interleaved per block in one process:
  (a) incremental + history windows (keep speech/text of every block, images of the last 2 blocks,
      actions of the previous block; evicted after each block),
  (b) incremental, no eviction,
  (c) re-prefill: rebuild the whole (windowed) context with a fresh cache every block, then decode
      the block with that cache (the authors' way).
Prints per-block latency at blocks 10, 30, 60, cache memory, and last
``incremental_vs_reprefill_at_block_60``.

    python benchmarks/streaming.py [--blocks 60] [--hidden 256] [--layers 4] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from transformers import LlamaConfig

from sa_moe.model import Expert, SAMoE, decode

SPEECH, ACTION = 0, 1
# segment tags: 0 speech in, 1 images, 2 text out, 3 action out
SEG_SPEECH, SEG_IMAGE, SEG_TEXT, SEG_ACTION = 0, 1, 2, 3


def block_inputs(rng: torch.Generator, hidden_speech: int, vocab: int):
    """Inputs of one block up to and including <bot>: ids, route, segment, embed mask, embeds."""
    ids, route, seg, emb = [], [], [], []
    ids += [1] + [0] * 5 + [2]
    route += [SPEECH] * 7
    seg += [SEG_SPEECH] * 7
    emb += [False] + [True] * 5 + [False]
    for _ in range(2):
        ids += [3] + torch.randint(10, vocab, (64,), generator=rng).tolist() + [4]
        route += [ACTION] * 66
        seg += [SEG_IMAGE] * 66
        emb += [False] * 66
    ids += [5]  # <bot>
    route += [SPEECH]
    seg += [SEG_TEXT]
    emb += [False]
    t = lambda x, dt=torch.long: torch.tensor([x], dtype=dt)  # noqa: E731
    embeds = torch.randn(5, hidden_speech, generator=rng)
    return t(ids), t(route), t(seg), t(emb, torch.bool), {SPEECH: embeds}


def keep_policy(block: int):
    def keep(m):
        return (
            (m.segment == SEG_SPEECH)
            | (m.segment == SEG_TEXT)
            | ((m.segment == SEG_IMAGE) & (m.block >= block - 1))
            | ((m.segment == SEG_ACTION) & (m.block >= block))
        )

    return keep


class Backend:
    """Runs one block: prefill its inputs, decode text and actions, optionally evict."""

    def __init__(self, model: SAMoE, evict: bool, reprefill: bool) -> None:
        self.model, self.evict, self.reprefill = model, evict, reprefill
        self.cache = model.new_cache(1)
        self.history: list[tuple] = []  # (ids, route, seg, emb, embeds, block) per chunk fed

    def _feed(self, ids, route, seg, emb, embeds, block, cache):
        return self.model(
            ids,
            route,
            cache=cache,
            embed_mask=emb,
            embeds=embeds,
            block_ids=torch.full_like(ids, block),
            segment_ids=seg,
        )

    def step(self, block: int, inputs, text_len: int = 10, action_len: int = 30) -> float:
        t0 = time.perf_counter()
        m = self.model
        ids, route, seg, emb, embeds = inputs
        if self.reprefill:
            cache = m.new_cache(1)
            kept = [h for h in self.history if keep_policy(block)(_Meta(h, block))]
            if kept:
                cat = [torch.cat([h[i] for h in kept], 1) for i in range(4)]
                pos = torch.cat([h[6] for h in kept], 1)
                e = [h[4] for h in kept if h[4] is not None]
                embs = {SPEECH: torch.cat([x[SPEECH] for x in e])} if e else None
                blk = torch.cat([torch.full_like(h[0], h[5]) for h in kept], 1)
                m(
                    cat[0],
                    cat[1],
                    position_ids=pos,
                    cache=cache,
                    embed_mask=cat[3],
                    embeds=embs,
                    block_ids=blk,
                    segment_ids=cat[2],
                )
                cache.next_position[:] = self.next_pos
        else:
            cache = self.cache
        start = int(cache.next_position) if not self.reprefill else self.next_pos
        out = self._feed(ids, route, seg, emb, embeds, block, cache)
        self._log(ids, route, seg, emb, embeds, block, start)
        with torch.no_grad():
            # text: force exactly text_len ids (no stop) from the speech expert, then <eot> + <boa>
            res = decode(
                m,
                cache,
                expert=SPEECH,
                logits=out.logits[SPEECH][-1:],
                max_new_tokens=text_len,
                block=block,
                segment=SEG_TEXT,
            )
            self._log_gen(res.item(0)[:-1], SPEECH, SEG_TEXT, block, start + ids.shape[1])
            p = int(cache.next_position)
            two = torch.tensor([[res.item(0)[-1], 6]])
            out = m(
                two,
                torch.tensor([[SPEECH, ACTION]]),
                position_ids=torch.tensor([[p, p + 1]]),
                cache=cache,
                block_ids=torch.full_like(two, block),
                segment_ids=torch.tensor([[SEG_TEXT, SEG_ACTION]]),
            )
            self._log(
                two[:, :1],
                torch.tensor([[SPEECH]]),
                torch.tensor([[SEG_TEXT]]),
                torch.tensor([[False]]),
                None,
                block,
                p,
            )
            self._log(
                two[:, 1:],
                torch.tensor([[ACTION]]),
                torch.tensor([[SEG_ACTION]]),
                torch.tensor([[False]]),
                None,
                block,
                p + 1,
            )
            res = decode(
                m,
                cache,
                expert=ACTION,
                logits=out.logits[ACTION][-1:],
                max_new_tokens=action_len,
                block=block,
                segment=SEG_ACTION,
            )
            self._log_gen(res.item(0)[:-1], ACTION, SEG_ACTION, block, p + 2)
            p = int(cache.next_position)
            last = torch.tensor([[res.item(0)[-1], 7]])  # last action id + <eoa>
            m(
                last,
                torch.tensor([[ACTION, ACTION]]),
                position_ids=torch.tensor([[p, p + 1]]),
                cache=cache,
                block_ids=torch.full_like(last, block),
                segment_ids=torch.full_like(last, SEG_ACTION),
            )
            self._log(
                last,
                torch.tensor([[ACTION, ACTION]]),
                torch.full_like(last, SEG_ACTION),
                torch.tensor([[False, False]]),
                None,
                block,
                p,
            )
            self.next_pos = p + 2
            if self.evict and not self.reprefill:
                cache.evict(keep_policy(block + 1))
        return time.perf_counter() - t0

    def _log(self, ids, route, seg, emb, embeds, block, start):
        pos = torch.arange(start, start + ids.shape[1])[None]
        self.history.append((ids, route, seg, emb, embeds, block, pos))

    def _log_gen(self, gen, expert, seg, block, start):
        if gen:
            ids = torch.tensor([gen])
            self._log(
                ids,
                torch.full_like(ids, expert),
                torch.full_like(ids, seg),
                torch.zeros_like(ids, dtype=torch.bool),
                None,
                block,
                start,
            )


class _Meta:
    """History chunk -> the RowMeta-like view keep_policy needs (one segment per chunk)."""

    def __init__(self, h, block):
        self.segment = h[2][0, 0]
        self.block = torch.tensor(h[5])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--blocks", type=int, default=60)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--layers", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    geo = dict(
        num_hidden_layers=args.layers,
        num_attention_heads=8,
        num_key_value_heads=4,
        head_dim=32,
        max_position_embeddings=32768,
    )
    speech = Expert.from_config(
        "speech",
        LlamaConfig(
            vocab_size=2048,
            hidden_size=args.hidden,
            intermediate_size=args.hidden * 3,
            rope_theta=5e5,
            **geo,
        ),
    )
    action = Expert.from_config(
        "action",
        LlamaConfig(
            vocab_size=4096,
            hidden_size=args.hidden,
            intermediate_size=args.hidden * 3,
            rope_theta=1e6,
            **geo,
        ),
    )
    model = SAMoE([speech, action]).eval()
    backends = {
        "a_incremental_windowed": Backend(model, evict=True, reprefill=False),
        "b_incremental_no_evict": Backend(model, evict=False, reprefill=False),
        "c_reprefill": Backend(model, evict=False, reprefill=True),
    }
    for b in backends.values():
        b.next_pos = 0
    lat = {k: [] for k in backends}
    rng = torch.Generator().manual_seed(0)
    print(
        f"model: 2 experts, hidden {args.hidden}, {args.layers} layers, 8 heads / 4 KV; "
        f"block = 7 speech + 132 image + 12 text + 32 action rows; threads={args.threads}"
    )
    with torch.no_grad():
        for blk in range(args.blocks):
            inputs = block_inputs(rng, args.hidden, 4096)
            for k, b in backends.items():
                lat[k].append(b.step(blk, inputs))

    def at(k: str, n: int) -> float:
        """Latency 'at block n': median of blocks n-4..n (one block alone is too noisy here)."""
        return statistics.median(lat[k][max(0, n - 5) : n])

    print("latency at block n = median of blocks n-4..n")
    for k, b in backends.items():
        at_s = "  ".join(f"block {n}: {at(k, n) * 1e3:7.1f} ms" for n in (10, 30, args.blocks))
        rows = len(b.cache) if not b.reprefill else sum(h[0].shape[1] for h in b.history)
        mem = b.cache.nbytes() / 2**20
        print(
            f"{k:24s} {at_s}   cache rows {rows:6d}  KV {mem:6.2f} MiB"
            if not b.reprefill
            else f"{k:24s} {at_s}   (fresh cache each block)"
        )
    a, c, n = "a_incremental_windowed", "c_reprefill", args.blocks
    print(f"a_flatness_interleaved_block60_over_block10: {at(a, n) / at(a, 10):.3f}")
    # Interleaved with (c)'s ever larger re-prefills, (a)'s late blocks run on a polluted cache
    # and allocator; its flatness is measured again with (a) alone.
    alone = Backend(model, evict=True, reprefill=False)
    alone.next_pos = 0
    rng = torch.Generator().manual_seed(0)
    lat["a_alone"] = []
    with torch.no_grad():
        for blk in range(args.blocks):
            lat["a_alone"].append(alone.step(blk, block_inputs(rng, args.hidden, 4096)))
    print(
        f"a_alone: block 10: {at('a_alone', 10) * 1e3:.1f} ms  block {n}: {at('a_alone', n) * 1e3:.1f} ms"
    )
    print(f"a_flatness_block60_over_block10: {at('a_alone', n) / at('a_alone', 10):.3f}")
    print(f"incremental_vs_reprefill_at_block_60: {at(c, n) / at(a, n):.2f}")


if __name__ == "__main__":
    main()
