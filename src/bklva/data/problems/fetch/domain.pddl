; fetch: a robot must bring a cup to the lab, but does not know in which room
; the cup is, and can only look into a room once its light is on.
; Written for bklva as its bundled example; shows sensing (:observe),
; an initial oneof clause, unknown atoms and a conditional effect.
(define (domain fetch)
  (:requirements :strips :typing :negative-preconditions :conditional-effects)
  (:types room item)
  (:predicates
    (at ?r - room)
    (connected ?a - room ?b - room)
    (in ?i - item ?r - room)
    (holding ?i - item)
    (light-on ?r - room)
    (lab ?r - room)
    (delivered ?i - item))

  (:action move
    :parameters (?from - room ?to - room)
    :precondition (and (at ?from) (connected ?from ?to))
    :effect (and (not (at ?from)) (at ?to)))

  (:action switch-on
    :parameters (?r - room)
    :precondition (and (at ?r) (not (light-on ?r)))
    :effect (light-on ?r))

  (:action sense-light
    :parameters (?r - room)
    :precondition (at ?r)
    :observe (light-on ?r))

  (:action look
    :parameters (?i - item ?r - room)
    :precondition (and (at ?r) (light-on ?r))
    :observe (in ?i ?r))

  (:action pick
    :parameters (?i - item ?r - room)
    :precondition (and (at ?r) (in ?i ?r) (not (holding ?i)))
    :effect (and (holding ?i) (not (in ?i ?r))))

  (:action drop
    :parameters (?i - item ?r - room)
    :precondition (and (at ?r) (holding ?i))
    :effect (and (not (holding ?i)) (in ?i ?r)
                 (when (lab ?r) (delivered ?i)))))
