"""A scripted VLM for the fake OpenAI-compatible server: answers by the schema it is sent."""

from __future__ import annotations

import json


def image_count(body: dict) -> int:
    return sum(1 for m in body["messages"] if isinstance(m["content"], list)
               for p in m["content"] if p.get("type") == "image_url")


def all_text(body: dict) -> str:
    out = []
    for m in body["messages"]:
        if isinstance(m["content"], str):
            out.append(m["content"])
        else:
            out += [p["text"] for p in m["content"] if p.get("type") == "text"]
    return "\n".join(out)


def schema_name(body: dict) -> str | None:
    rf = body.get("response_format")
    return rf["json_schema"]["name"] if rf else None


def answer(req) -> str:
    """Deterministic, valid answers: free text without a schema, else a schema-shaped object.

    Axis queries alternate 'large' offsets so the combination rule is exercised."""
    body = req.json
    name = schema_name(body)
    if name is None:
        return "The blue cube is to the left of and above the target."
    props = body["response_format"]["json_schema"]["schema"]["properties"]
    if name.startswith("Axis_"):
        first = props["action"]["enum"][0]
        return json.dumps({"analysis": "off along this axis", "action": first,
                           "offset": "large" if first == "up" else "small"})
    if name.startswith("Action_"):
        return json.dumps({"analysis": "left of the goal", "action": "forward"})
    if name.startswith("Directions_"):  # one direction per axis: the first of each
        return json.dumps({k: v["enum"][0] for k, v in props.items() if "enum" in v})
    return json.dumps({"analysis": "roughly", "dx": 0.03, "dy": -0.05, "dz": 0.01})
