; A corridor of cells with a treasure in one of the cells marked possible and a trap in
; some of the risky ones. Moving senses (by the default sensing) whether the treasure glints
; where the robot stands; listening tells whether a neighbour creaks (a trap). Written for
; bklva's tests in LW1's dialect: such-that, :default-sensing, :var-group, a binary
; variable, and a sensed condition over an atom the moves change.
(define (domain corridor)
  (:types cell)
  (:predicates (adj ?a ?b - cell) (possible ?c - cell) (risky ?c - cell)
               (robot-at ?c - cell) (treasure-at ?c - cell) (trap-at ?c - cell)
               (glint) (creak-at ?c - cell) (have-treasure))

  (:variable robot (forall (?c - cell) (robot-at ?c)))
  (:variable treasure (forall (?c - cell) (when (possible ?c) (treasure-at ?c))))
  (:variable (trap ?c - cell) such-that (risky ?c) (trap-at ?c))
  (:obs-variable shine (glint))
  (:obs-variable (creak ?c - cell) (creak-at ?c))
  (:var-group (traps) (forall (?c - cell) such-that (risky ?c) (trap ?c)))

  (:default-sensing
    (model-for shine (glint) (exists (?c - cell) (and (robot-at ?c) (treasure-at ?c))))
    (model-for shine (not (glint)) (forall (?c - cell) (or (not (robot-at ?c)) (not (treasure-at ?c))))))

  (:action move
    :parameters (?a ?b - cell)
    :precondition (and (robot-at ?a) (adj ?a ?b) (not (trap-at ?b)))
    :effect (and (not (robot-at ?a)) (robot-at ?b)))

  (:action listen
    :parameters (?a - cell)
    :precondition (robot-at ?a)
    :sensing (forall (?b - cell) such-that (adj ?a ?b)
               (model-for (creak ?b) (creak-at ?b) (trap-at ?b))
               (model-for (creak ?b) (not (creak-at ?b)) (not (trap-at ?b)))))

  (:action dig
    :parameters (?a - cell)
    :precondition (and (robot-at ?a) (treasure-at ?a))
    :effect (have-treasure))
)
