"""A drag of a scene's pose, move by move, for the tests of the rigid steps."""


def dragged(deformer, case, moves, every):
    """Drag the case's pose in ``moves`` moves, one warm step each; yield ``(transforms, RigidSteps)``
    after every ``every``-th move."""
    steps = None
    for k in range(1, moves + 1):
        transforms = case.transforms(k / moves)
        if steps is None:
            steps = deformer.rigid_steps(transforms)
        else:
            steps.retarget(transforms)
        steps.step()
        if k % every == 0:
            yield transforms, steps
