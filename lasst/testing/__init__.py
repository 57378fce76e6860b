"""Tiny CLIP-shaped models for tests and benchmarks (no network, no downloaded weights).

`save_tiny_clip(directory)` builds a small `CLIPModel` (few layers, small width) and a tiny
byte-level BPE vocabulary learnt from a few room phrases, and writes both with
`save_pretrained`, so they load through exactly the code path a user's model takes
(`lasst.clip.load_clip(directory)`). `save_clip_sized(directory, ...)` does the same at any
size, e.g. ViT-B/32's, for benchmarks (the cost does not depend on the weights' values).
"""

from __future__ import annotations

import collections
import json
from pathlib import Path

_CORPUS = ("a room with wooden floor steel refrigerator marble table leather sofa brick wall "
           "red chair human face english alphabet lighting blue green white black carpet door "
           "window bed cabinet curtain").split()

#: A 125-word prompt whose decisive words come last (past CLIP's 77 tokens under any vocabulary:
#: it has more than 77 words), for the tests of the prompt length limit.
LONG_PROMPT = (
    "a warm honey coloured oak parquet floor laid in a tight herringbone pattern, with narrow"
    " boards of slightly different tones, a satin finish that catches the light from the tall"
    " windows, fine visible grain and small dark knots, soft wear paths near the doorway and "
    "in front of the sofa, thin gaps between the boards where the wood has shrunk over many "
    "dry winters, a few faint scratches from chair legs, a worn rug corner lifted at one "
    "edge, dust in the seams along the skirting, the whole floor glowing amber in the late "
    "afternoon sun like an old Parisian apartment, and above all the boards must be made of "
    "deep green veined marble with gold inlays rather than wood, polished to a mirror shine"
)


def _byte_alphabet() -> list[str]:
    """The 256 printable stand-ins byte-level BPE uses for raw bytes (GPT-2/CLIP convention)."""
    printable = (list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1))
                 + list(range(ord("®"), ord("ÿ") + 1)))
    chars, extra = [], 0
    for b in range(256):
        if b in printable:
            chars.append(chr(b))
        else:
            chars.append(chr(256 + extra))
            extra += 1
    return chars


def tiny_bpe(num_merges: int = 60) -> tuple[dict[str, int], list[str]]:
    """Learn a small CLIP-style BPE (word-final symbols end in '</w>') from a fixed corpus."""
    alphabet = _byte_alphabet()
    vocab_list = alphabet + [c + "</w>" for c in alphabet]
    words = collections.Counter(tuple(w[:-1]) + (w[-1] + "</w>",) for w in _CORPUS)
    merges: list[str] = []
    for _ in range(num_merges):
        pairs: collections.Counter = collections.Counter()
        for word, count in words.items():
            for a, b in zip(word, word[1:]):
                pairs[(a, b)] += count
        if not pairs:
            break
        (a, b), _ = max(pairs.items(), key=lambda kv: (kv[1], kv[0]))
        merges.append(f"{a} {b}")
        vocab_list.append(a + b)
        merged = collections.Counter()
        for word, count in words.items():
            out, i = [], 0
            while i < len(word):
                if i + 1 < len(word) and word[i] == a and word[i + 1] == b:
                    out.append(a + b)
                    i += 2
                else:
                    out.append(word[i])
                    i += 1
            merged[tuple(out)] += count
        words = merged
    vocab_list += ["<|startoftext|>", "<|endoftext|>"]
    return {tok: i for i, tok in enumerate(vocab_list)}, merges


def save_tiny_tokenizer(directory: str | Path):
    """Write the tiny BPE's ``vocab.json``/``merges.txt`` into `directory`; returns
    ``(CLIPTokenizer, vocab)``."""
    from transformers import CLIPTokenizer

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    vocab, merges = tiny_bpe()
    (directory / "vocab.json").write_text(json.dumps(vocab))
    (directory / "merges.txt").write_text("#version: 0.2\n" + "\n".join(merges) + "\n")
    tokenizer = CLIPTokenizer(vocab=str(directory / "vocab.json"),
                              merges=str(directory / "merges.txt"))
    return tokenizer, vocab


def save_clip_sized(directory: str | Path, *, hidden: int, layers: int, heads: int,
                    text_hidden: int | None = None, text_layers: int | None = None,
                    text_heads: int | None = None,
                    projection_dim: int = 16, patch_size: int = 32, image_size: int = 224,
                    seed: int = 0) -> Path:
    """Save a CLIP model of the given size plus the tiny tokenizer to `directory`."""
    from transformers import CLIPConfig, CLIPModel

    directory = Path(directory)
    tokenizer, vocab = save_tiny_tokenizer(directory)
    eos = vocab["<|endoftext|>"]
    th = text_hidden or hidden
    config = CLIPConfig(
        text_config=dict(vocab_size=len(vocab), hidden_size=th, intermediate_size=4 * th,
                         num_hidden_layers=text_layers or layers,
                         num_attention_heads=text_heads or heads,
                         max_position_embeddings=77, bos_token_id=vocab["<|startoftext|>"],
                         eos_token_id=eos, pad_token_id=eos),
        vision_config=dict(hidden_size=hidden, intermediate_size=4 * hidden,
                           num_hidden_layers=layers, num_attention_heads=heads,
                           image_size=image_size, patch_size=patch_size),
        projection_dim=projection_dim,
    )
    import torch  # here, not at import: the synthetic rooms beside this need no torch

    torch.manual_seed(seed)
    model = CLIPModel(config)
    model.save_pretrained(directory)
    tokenizer.save_pretrained(directory)
    return directory


def save_tiny_clip(directory: str | Path, seed: int = 0) -> Path:
    """A CLIP with 2 layers of width 32 per tower: milliseconds per image on a CPU."""
    return save_clip_sized(directory, hidden=32, layers=2, heads=2, seed=seed)


def save_vit_b32_sized_clip(directory: str | Path, seed: int = 0) -> Path:
    """A randomly initialised CLIP with ViT-B/32's image tower (12 layers, width 768, patch 32)
    and text tower (12 layers, width 512), for benchmarks only."""
    return save_clip_sized(directory, hidden=768, layers=12, heads=12, text_hidden=512, text_heads=8,
                           projection_dim=512, seed=seed)


def save_tiny_clipseg(directory: str | Path, seed: int = 0, image_size: int = 64) -> Path:
    """A randomly initialised CLIPSeg (2-layer towers of width 32, a small decoder) with the tiny
    tokenizer and an image processor, saved with `save_pretrained` so it loads through
    `lasst.labeling.segmenter.load_segmenter(directory)` like a user's model."""
    from transformers import (CLIPSegConfig, CLIPSegForImageSegmentation, CLIPSegProcessor,
                              ViTImageProcessor)

    directory = Path(directory)
    tokenizer, vocab = save_tiny_tokenizer(directory)
    eos = vocab["<|endoftext|>"]
    config = CLIPSegConfig(
        text_config=dict(vocab_size=len(vocab), hidden_size=32, intermediate_size=64,
                         num_hidden_layers=2, num_attention_heads=2, max_position_embeddings=77,
                         bos_token_id=vocab["<|startoftext|>"], eos_token_id=eos,
                         pad_token_id=eos),
        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                           num_attention_heads=2, image_size=image_size, patch_size=16),
        projection_dim=16, reduce_dim=16, extract_layers=[0, 1], decoder_num_attention_heads=2,
        decoder_intermediate_size=32)
    import torch  # here, not at import: the synthetic rooms beside this need no torch

    torch.manual_seed(seed)
    model = CLIPSegForImageSegmentation(config)
    model.save_pretrained(directory)
    processor = CLIPSegProcessor(
        image_processor=ViTImageProcessor(size={"height": image_size, "width": image_size},
                                          image_mean=[0.485, 0.456, 0.406],
                                          image_std=[0.229, 0.224, 0.225]),
        tokenizer=tokenizer)
    processor.save_pretrained(directory)
    return directory
