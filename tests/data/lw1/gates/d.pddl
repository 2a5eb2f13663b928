; Each gate column is open at one row only; the robot sees whether the cells next to it are
; open. Written for bklva's tests in the older ':sensing-model' form of LW1's dialect ('when'
; over a state atom) with a variable whose values are limited by '(when C atom)'.
(define (domain gates)
  (:requirements :strips :typing)
  (:types col pos)
  (:predicates (adj ?i ?j - pos) (at ?i - pos) (opened ?i - pos) (at-col ?c - col ?i - pos))

  (:variable (gate-at ?c - col) (forall (?i - pos) (when (at-col ?c ?i) (opened ?i))))

  (:action look
    :parameters (?i - pos)
    :precondition (at ?i)
    :sensing-model (forall (?j - pos) (when (adj ?i ?j) (opened ?j))))

  (:action move
    :parameters (?i ?j - pos)
    :precondition (and (adj ?i ?j) (at ?i) (opened ?j))
    :effect (and (not (at ?i)) (at ?j)))
)
