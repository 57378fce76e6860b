"""Prompts of a run: `{category: prompt}` resolved against the categories a scene holds.

`resolve_prompts` is the one place a prompt is validated (the command line, the API and the
worker all call it), so every bad input gets the same one-sentence message.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from .categories import Category, resolve_category

IMAGE_PREFIX = "image:"


class PromptError(ValueError):
    """A prompt that cannot be used; the message is one sentence meant for the user."""


@dataclass(frozen=True)
class PromptSpec:
    """One category to restyle: a text prompt or a style image."""

    category: Category
    text: str | None = None
    image: Path | None = None

    @property
    def label(self) -> str:
        """The prompt as the user wrote it (`image:PATH` for a style image)."""
        return self.text if self.text is not None else f"{IMAGE_PREFIX}{self.image}"


def _present_listing(present: Mapping[int, int]) -> str:
    items = sorted(present.items(), key=lambda kv: (-kv[1], kv[0]))
    listing = ", ".join(f"{resolve_category(i).name} ({i}): {n} vertices" for i, n in items)
    return listing or "none (every vertex is unlabelled)"


def resolve_prompts(prompts: Mapping[str, str], present: Mapping[int, int], *,
                    whole_room: bool = False) -> list[PromptSpec]:
    """Resolve `{category name, alias or id: prompt}` against the scene's categories.

    present: NYU40 id -> vertex count of the scene (`Scene.categories()`); ids with no vertex
    count as absent. whole_room: the run restyles every vertex with the prompts joined
    (mask="none"), so a category need not be in the scene: an unlabelled scan can be styled.
    A prompt `image:PATH` names a style image file. Returns one `PromptSpec` per entry, in the
    order given; raises `PromptError` for: no prompt at all, an unknown
    category, the unlabelled category, a category absent from the scene, two entries naming
    one category, an empty prompt, a style image reference without a path or whose file does
    not exist.
    """
    if not isinstance(prompts, Mapping) or not prompts:
        raise PromptError('no prompt given; use e.g. --prompt floor="wooden floor"')
    have = {int(i): int(n) for i, n in present.items() if int(n) > 0}
    specs: list[PromptSpec] = []
    seen: dict[int, str] = {}
    for key, value in prompts.items():
        try:
            cat = resolve_category(key)
        except ValueError as exc:
            raise PromptError(str(exc)) from None
        if cat.id == 0:
            raise PromptError("category 'unlabelled' (0) cannot be given a prompt")
        if cat.id not in have and not whole_room:
            raise PromptError(f"category '{cat.name}' ({cat.id}) is not in this scene; present: "
                              f"{_present_listing(have)}")
        if cat.id in seen:
            raise PromptError(f"category '{cat.name}' is given more than one prompt "
                              f"({seen[cat.id]!r} and {key!r})")
        seen[cat.id] = str(key)
        if not isinstance(value, str):
            raise PromptError(f"the prompt for '{cat.name}' must be text; got "
                              f"{type(value).__name__}")
        text = value.strip()
        if not text:
            raise PromptError(f"the prompt for '{cat.name}' is empty")
        if text.startswith(IMAGE_PREFIX):
            ref = text[len(IMAGE_PREFIX):].strip()
            if not ref:
                raise PromptError(f"the style image reference for '{cat.name}' names no file; "
                                  f"write image:PATH")
            path = Path(ref).expanduser()
            if not path.is_file():
                raise PromptError(f"style image for '{cat.name}' not found: {path}")
            specs.append(PromptSpec(cat, image=path))
        else:
            specs.append(PromptSpec(cat, text=text))
    return specs


# --- CLIP's text length --------------------------------------------------------------------------
#: CLIP's text context: every released CLIP encodes at most 77 tokens, start and end included.
#: A model's own ``text_config.max_position_embeddings`` overrides it where the model is at hand.
CLIP_CONTEXT_TOKENS = 77

# CLIP's pre-tokenisation (the split before byte-pair encoding): each piece becomes one token or
# more, so the number of pieces is a lower bound of the token count under any CLIP vocabulary.
_CLIP_PIECES = (r"""<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|\p{L}+|\p{N}"""
                r"""|[^\s\p{L}\p{N}]+""")


class PromptTooLongError(PromptError):
    """A text CLIP would have to cut: over its token limit."""


@dataclass(frozen=True)
class TokenCounter:
    """How many tokens CLIP's text encoder reads from a text, start and end tokens included.

    ``exact``: counted by the model's own tokenizer. Otherwise ``count`` is a lower bound
    (``min_clip_tokens``): a text it refuses is too long under any CLIP vocabulary, and a text
    it lets through is checked again by whoever holds the tokenizer (the worker, the CLI).
    """

    count: Callable[[str], int]
    limit: int = CLIP_CONTEXT_TOKENS
    exact: bool = True


def min_clip_tokens(text: str) -> int:
    """A lower bound of the tokens CLIP makes of ``text`` without its tokenizer: the pieces of
    CLIP's pre-tokenisation (runs of letters, single digits, runs of other symbols) of the text
    normalised as CLIP's tokenizers do (NFC, lower case), plus the start and end tokens.
    Byte-pair encoding turns each piece into at least one token.

    Every step errs low: lower case before the split (as the tokenizers do), and control
    characters and combining marks dropped (the slow tokenizer removes both; dropping a character
    never splits a piece in two)."""
    import unicodedata

    import regex

    clean = "".join(c for c in unicodedata.normalize("NFC", text).lower()
                    if c.isspace() or not (unicodedata.category(c).startswith("C")
                                           or unicodedata.category(c) == "Mn"))
    return len(regex.findall(_CLIP_PIECES, clean, flags=regex.IGNORECASE)) + 2


def estimated_counter(limit: int = CLIP_CONTEXT_TOKENS) -> TokenCounter:
    """The counter to use where no tokenizer can be loaded: ``min_clip_tokens`` (never refuses a
    text CLIP would accept)."""
    return TokenCounter(min_clip_tokens, limit, exact=False)


def tokenizer_counter(tokenizer, limit: int | None = None) -> TokenCounter:
    """The exact counter of a Hugging Face CLIP tokenizer (its ids include start and end)."""
    def count(text: str) -> int:
        return len(tokenizer(text, verbose=False)["input_ids"])

    return TokenCounter(count, int(limit or CLIP_CONTEXT_TOKENS), exact=True)


def guide_counter(clip) -> TokenCounter:
    """The exact counter of a loaded `lasst.clip.ClipGuide` (its tokenizer and its model's text
    context)."""
    text_config = getattr(clip.model.config, "text_config", clip.model.config)
    return tokenizer_counter(clip.tokenizer, getattr(text_config, "max_position_embeddings", None))


def _text_context(source: str, is_dir: bool) -> int | None:
    """``text_config.max_position_embeddings`` of a saved model's ``config.json`` (read as JSON:
    transformers' configuration classes import torch), or None."""
    import json
    from pathlib import Path as _Path

    if is_dir:
        path = _Path(source) / "config.json"
    else:
        from huggingface_hub import try_to_load_from_cache

        try:
            found = try_to_load_from_cache(source, "config.json")
        except ValueError:
            found = None
        path = _Path(found) if isinstance(found, str) else None
    try:
        value = json.loads(path.read_text())["text_config"]["max_position_embeddings"]
    except (AttributeError, OSError, ValueError, KeyError, TypeError):
        return None
    return value if isinstance(value, int) and value > 2 else None


def _tokenizer_files(source: str, is_dir: bool) -> bool:
    """Whether a saved tokenizer's vocabulary (``tokenizer.json`` or ``vocab.json``) is there."""
    from pathlib import Path as _Path

    names = ("tokenizer.json", "vocab.json")
    if is_dir:
        return any((_Path(source) / n).is_file() for n in names)
    from huggingface_hub import try_to_load_from_cache

    try:
        return any(isinstance(try_to_load_from_cache(source, n), str) for n in names)
    except ValueError:      # not a hub id either (HFValidationError)
        return False


def load_token_counter(model: str) -> TokenCounter:
    """The exact counter of ``model``'s tokenizer (a local directory or the Hugging Face cache;
    never the network: a process without the model must not wait on the hub), else
    ``estimated_counter()``. Its limit is the model's ``text_config.max_position_embeddings``
    (77 where the configuration does not say).

    Only the fast tokenizer and ``config.json`` are read (no torch, about 60 MB), so that the API
    process can count too."""
    from pathlib import Path as _Path

    try:
        from transformers import CLIPTokenizerFast
        from transformers.utils import logging as hf_logging
    except ImportError:
        return estimated_counter()
    path = _Path(model).expanduser()
    source = str(path) if path.is_dir() else model
    # transformers builds an empty tokenizer (every text: unknown tokens) from a directory or
    # cache without the vocabulary rather than failing, so look for the files first, and refuse
    # a vocabulary smaller than byte-level BPE's base (every byte, plain and word-final).
    if not _tokenizer_files(source, path.is_dir()):
        return estimated_counter()
    verbosity = hf_logging.get_verbosity()
    hf_logging.set_verbosity_error()
    try:
        tokenizer = CLIPTokenizerFast.from_pretrained(source, local_files_only=True)
    except (OSError, ValueError, KeyError, TypeError):
        return estimated_counter()
    finally:
        hf_logging.set_verbosity(verbosity)
    if len(tokenizer) < 512:
        return estimated_counter()
    return tokenizer_counter(tokenizer, _text_context(source, path.is_dir()))


def clip_texts(prompts: Sequence[tuple[str, str]], template: str = "a room with {}",
               mask: str = "gt", forbidden: Sequence[str] = ()) -> list[tuple[str, str]]:
    """``(what, text)`` for every text CLIP's text encoder reads in a run: each text prompt in
    ``template``, with ``mask="none"`` and several prompts also their joined text (as
    ``lasst.optimize.run_targets`` joins them), and each forbidden prompt as given.

    prompts: ``(category name, prompt)``; style images (``image:PATH``) are not text.
    """
    texts = [t for _, t in prompts if not t.strip().startswith(IMAGE_PREFIX)]
    out = [(f"the prompt for '{name}' (in the template {template!r})",
            template.format(text.strip()))
           for name, text in prompts if not text.strip().startswith(IMAGE_PREFIX)]
    if mask == "none" and len(prompts) > 1 and len(texts) == len(prompts):
        out.append((f"the prompts joined for mask=none (in the template {template!r})",
                    template.format(",".join(t.strip() for t in texts))))
    out += [(f"the forbidden prompt {_quote(f)}", f) for f in forbidden]
    return out


def _quote(text: str, n: int = 40) -> str:
    return repr(text if len(text) <= n else text[:n] + "…")


def check_token_limit(texts: Sequence[tuple[str, str]], counter: TokenCounter) -> None:
    """Raise `PromptTooLongError` for the first text over ``counter.limit`` tokens: CLIP would cut
    it, and the words past the limit (often the ones that matter) would be lost silently."""
    for what, text in texts:
        n = counter.count(text)
        if n > counter.limit:
            size = f"{n} tokens" if counter.exact else f"at least {n} tokens"
            raise PromptTooLongError(f"{what} is {size} long with CLIP's start and end tokens, "
                                     f"over CLIP's limit of {counter.limit} tokens; shorten it")


def check_prompt_tokens(prompts: Sequence[tuple[str, str]] | Sequence[PromptSpec], settings,
                        counter: TokenCounter) -> None:
    """`check_token_limit` over every text of a run: ``prompts`` as ``(category, prompt)`` pairs
    or resolved `PromptSpec`s; ``settings`` a `StylizeSettings` or its ``to_dict()``."""
    pairs = [(p.category.name, p.label) if isinstance(p, PromptSpec) else (str(p[0]), str(p[1]))
             for p in prompts]
    get = settings.get if isinstance(settings, Mapping) else (
        lambda name, default=None: getattr(settings, name, default))
    check_token_limit(clip_texts(pairs, get("text_template", "a room with {}"),
                                 get("mask", "gt"), tuple(get("forbidden", ()) or ())), counter)
