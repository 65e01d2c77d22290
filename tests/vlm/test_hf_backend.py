"""The hf backend on a tiny random-weight LLaVA built offline (no download, no Hub)."""

from __future__ import annotations

import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

from recovlm.vlm import ImagePart, Message, ParseError, make_client  # noqa: E402

WORDS = ["<pad>", "<s>", "</s>", "<unk>", "<image>", "USER", "SYSTEM", "ASSISTANT", ":",
         "{", "}", '"direction"', '"up"', ",", "hello", "red", "cube", "where"] + \
        [f"w{i}" for i in range(46)]
TEMPLATE = ("{% for m in messages %}{{ m['role'].upper() }} : {% for c in m['content'] %}"
            "{% if c['type'] == 'image' %}<image> {% else %}{{ c['text'] }} {% endif %}"
            "{% endfor %}{% endfor %}{% if add_generation_prompt %}ASSISTANT : {% endif %}")


def build_tiny_llava(folder) -> None:
    import torch
    from tokenizers import AddedToken, Tokenizer, models, pre_tokenizers
    from transformers import (CLIPImageProcessor, CLIPVisionConfig, LlamaConfig, LlavaConfig,
                              LlavaForConditionalGeneration, LlavaProcessor,
                              PreTrainedTokenizerFast)

    vocab = {w: i for i, w in enumerate(WORDS)}
    tk = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    tk.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=tk, bos_token="<s>", eos_token="</s>",
                                        unk_token="<unk>", pad_token="<pad>")
    # the processor repeats <image> without spaces: it must be an added (split-out) token
    tokenizer.add_tokens([AddedToken("<image>", special=True, normalized=False)],
                         special_tokens=True)
    vision = CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                              num_attention_heads=2, image_size=32, patch_size=8,
                              projection_dim=32)
    text = LlamaConfig(vocab_size=len(WORDS), hidden_size=32, intermediate_size=64,
                       num_hidden_layers=1, num_attention_heads=2, num_key_value_heads=2,
                       max_position_embeddings=256, pad_token_id=0, bos_token_id=1,
                       eos_token_id=2)
    config = LlavaConfig(vision_config=vision, text_config=text,
                         image_token_index=vocab["<image>"], vision_feature_layer=-1,
                         vision_feature_select_strategy="default")
    torch.manual_seed(0)
    LlavaForConditionalGeneration(config).eval().save_pretrained(folder)
    processor = LlavaProcessor(
        image_processor=CLIPImageProcessor(size={"shortest_edge": 32},
                                           crop_size={"height": 32, "width": 32}),
        tokenizer=tokenizer, patch_size=8, vision_feature_select_strategy="default",
        chat_template=TEMPLATE, image_token="<image>", num_additional_image_tokens=1)
    processor.save_pretrained(folder)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tiny-llava")
    build_tiny_llava(folder)
    return folder


@pytest.fixture(scope="module")
def client(tiny_model):
    return make_client(f"hf:{tiny_model}", device="cpu", max_new_tokens=6)


def test_generates_greedily_with_image(client, tiny_model, frame):
    msgs = [Message.system("hello"), Message.user("where red cube", ImagePart(frame))]
    a = client.complete(msgs)
    b = client.complete(msgs)
    assert client.name == f"hf:{tiny_model}"
    assert a.text == b.text and a.text  # greedy: same answer twice
    assert 0 < a.usage.output_tokens <= 6
    assert a.usage.input_tokens > 16  # the image expands to 16 patch tokens
    assert a.cost_usd is None and a.request_bytes > 1000


def test_text_only_and_param_names(client):
    r = client.complete([Message.user("hello")], max_tokens=2, temperature=0.0, seed=1)
    assert r.usage.output_tokens <= 2


def test_schema_failure_is_a_parse_error(client):
    # random weights cannot produce valid JSON; the error must carry the response
    from tests.vlm.conftest import Move
    with pytest.raises(ParseError) as ei:
        client.complete([Message.user("where")], Move)
    assert ei.value.response is not None and ei.value.response.usage.output_tokens > 0


def test_no_chat_template_is_a_clear_error(tmp_path, tiny_model):
    import shutil
    folder = tmp_path / "m"
    shutil.copytree(tiny_model, folder)
    for f in folder.glob("chat_template*"):
        f.unlink()
    pc = folder / "processor_config.json"
    if pc.exists():
        import json
        data = json.loads(pc.read_text())
        data.pop("chat_template", None)
        pc.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="chat template"):
        make_client(f"hf:{folder}", device="cpu")


def test_a_missing_or_empty_model_folder_is_one_line(tmp_path):
    from typer.testing import CliRunner

    from recovlm.cli import app

    (tmp_path / "empty").mkdir()
    for path in (tmp_path / "nowhere", tmp_path / "empty"):
        result = CliRunner().invoke(app, ["run", "rotation", "--policy", "vlm", "--vlm",
                                          f"hf:{path}", "--episodes", "1", "--no-frames",
                                          "--out", str(tmp_path / "o")])
        assert result.exit_code != 0 and "Traceback" not in result.output, result.output
        lines = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
        assert len(lines) == 1 and "hf backend" in lines[0], result.output


def test_a_hub_id_loads_from_the_hubs_cache_and_records_its_revision(tmp_path, tiny_model,
                                                                    monkeypatch):
    """``hf:OWNER/NAME`` goes through huggingface_hub's snapshot_download: here the Hub cannot
    be reached, so the tiny model is put in the cache layout a download leaves (a snapshot
    per commit, refs/main naming it) and the Hub is told to stay offline. Without the cache
    entry it is one line saying the Hub cannot be reached."""
    import shutil

    from huggingface_hub import constants

    commit = "0123456789abcdef0123456789abcdef01234567"
    repo = tmp_path / "hub" / "models--tiny--llava"
    shutil.copytree(tiny_model, repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    client = make_client("hf:tiny/llava", device="cpu", max_new_tokens=4)
    assert client.name == "hf:tiny/llava" and client.settings()["revision"] == commit
    assert client.complete([Message.user("hello")]).text is not None
    with pytest.raises(ValueError, match="not in the Hub's local cache and the Hub cannot be "
                                         "reached"):
        make_client("hf:tiny/absent", device="cpu")
