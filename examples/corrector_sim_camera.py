"""Your own loop with recovlm's method in it: the simulator plays the camera and the arm.

    python examples/corrector_sim_camera.py                  # offline: the literal answerer
    python examples/corrector_sim_camera.py openai:gpt-4o    # a real model (OPENAI_API_KEY)

Each step: take the images, ask the Corrector for a decision, turn it into a relative move,
move the arm. On a real robot, replace ``camera()`` by your cameras and ``arm_move()`` by your
arm (or by ``RobotClient.step`` against ``recovlm robot-server``).
"""

from __future__ import annotations

import sys

import numpy as np

from recovlm.corrector import Corrector
from recovlm.tasks.registry import make_task


def main(model: str = "literal:", seed: int = 3) -> dict[str, float]:
    corrector = Corrector(model, "full", "target-reach")
    sim = make_task("target-reach", key_visual_elements=corrector.key_visual_elements)
    try:
        sim.reset(seed)

        def camera() -> dict[str, np.ndarray]:
            return sim.observe().images

        def arm_move(translation_m) -> None:
            sim.world.move_ee(np.asarray(translation_m, float))

        start = sim.metrics()
        for _ in range(sim.protocol.max_steps):
            decision = corrector.decide(camera())
            move = corrector.move(decision)
            print(f"step {decision.info['step']:2d}: {move.label:<18} "
                  f"{np.round(move.translation_m, 4).tolist()}")
            if move.kind == "stop":
                break
            if move.kind == "move":
                arm_move(move.translation_m)
        end = sim.metrics()
        print(f"coverage {start['coverage']:.2f} -> {end['coverage']:.2f}, "
              f"pixel distance {start['pixel_distance']:.0f} -> {end['pixel_distance']:.0f}")
        return {"start": start["coverage"], "end": end["coverage"]}
    finally:
        sim.close()


if __name__ == "__main__":
    main(*(sys.argv[1:2] or []))
