"""The simulated labyrinth: the rig and its settings (:mod:`.rig`, :mod:`.config`,
:mod:`.presets`), the physics with its walls, holes and surface (:mod:`.physics`,
:mod:`.collision`, :mod:`.surface`), the true parameters the planner never gets
(:mod:`.mismatch`) and the state estimator (:mod:`.kalman`)."""
