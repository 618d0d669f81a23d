-- Schema version 4: how each logged move approached its pose. A fit from the move history
-- needs it: a gear's play puts a pose approached in the positive direction (compensation
-- minus play) away from the same pose approached negatively, so the history fit needs each
-- axis's last direction and the backlash compensation the firmware applied then.
-- Applied once, in one transaction, by tessera-store. Never edit a released migration: add one.

-- +1: the axis's last motion before the image was positive, -1: negative, NULL: not known.
ALTER TABLE moves ADD COLUMN alpha_approach INTEGER CHECK (alpha_approach IN (-1, 1));
ALTER TABLE moves ADD COLUMN beta_approach INTEGER CHECK (beta_approach IN (-1, 1));
-- The backlash compensation the firmware applied during the move, deg (NULL: not known).
ALTER TABLE moves ADD COLUMN alpha_compensation_deg REAL;
ALTER TABLE moves ADD COLUMN beta_compensation_deg REAL;
