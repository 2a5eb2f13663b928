; A monster waits in one of two cells; next to it the robot smells it. Written for bklva's
; tests in the older ':sensing-model' form of LW1's dialect ('when' over an observable atom).
(define (domain smell)
  (:requirements :strips :typing)
  (:types cell)
  (:constants p11 p12 p13 p21 p22 p23 - cell)
  (:predicates (adj ?a ?b - cell) (at ?a - cell) (monster-at ?a - cell) (stench ?a - cell))

  (:variable robot-pos (forall (?a - cell) (at ?a)))
  (:variable monster (monster-at p12) (monster-at p22))
  (:obs-variable (stench-at ?a - cell) (stench ?a))

  (:action smell
    :parameters (?i - cell)
    :precondition (at ?i)
    :sensing-model
      (and (forall (?p - cell) (when (and (adj ?i ?p) (monster-at ?p)) (stench ?i)))
           (when (forall (?p - cell) (or (not (adj ?i ?p)) (not (monster-at ?p)))) (not (stench ?i)))))

  (:action move
    :parameters (?i ?j - cell)
    :precondition (and (adj ?i ?j) (at ?i) (not (monster-at ?j)))
    :effect (and (not (at ?i)) (at ?j)))
)
