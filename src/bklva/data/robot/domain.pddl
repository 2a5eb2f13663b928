; The belief-space robot domain of bklva's simulated tasks.
; Operators follow the appendix of "Seeing is Believing" (MoveToReachObject,
; MoveToHandViewObject, MoveToBodyViewObject, MoveToHandViewObjectFromTop,
; PickObjectFromTop, PlaceObjectOnTop, the cup-content and drawer-content
; observations), plus what the tasks need: opening and closing drawers,
; taking objects out of and putting them into containers, weighing on a scale.
; Sensing actions say what they observe (:observe); the K-translation makes
; the known-true / known-false fluents, so none are written here.
; The prompt text of each visual predicate is in bklva/tasks/predicates.py.
(define (domain robot)
  (:requirements :strips :typing :negative-preconditions :conditional-effects :equality)
  (:types robot baseobject - object
          movable immovable - baseobject
          cup block sealedbox - movable
          surface drawer receptacle scale - immovable)
  (:predicates
    ; visual: evaluated from the cameras
    (On ?m - movable ?s - immovable)
    (Inside ?m - movable ?c - immovable)
    (Blocking ?a - baseobject ?b - baseobject)
    (NotBlocked ?o - baseobject)
    (NotInsideAnyContainer ?m - movable)
    (InHandViewFromTop ?r - robot ?m - movable)
    ; sensed: revealed only by the observation actions
    (ContainerEmpty ?c - baseobject)
    ; the robot's own state, known without looking
    (HandEmpty ?r - robot)
    (Holding ?r - robot ?m - movable)
    (Reachable ?r - robot ?o - baseobject)
    (InHandView ?r - robot ?m - movable)
    (InView ?r - robot ?m - movable)
    (DrawerOpen ?d - drawer)
    ; properties that come with an object's type
    (IsPlaceable ?m - movable)
    (IsCup ?m - movable)
    (HasFlatTopSurface ?s - immovable)
    (IsOpenContainer ?c - immovable))

  (:action MoveToReachObject
    :parameters (?r - robot ?o - baseobject)
    :precondition (and (NotBlocked ?o) (not (Holding ?r ?o)) (not (Reachable ?r ?o)))
    :effect (Reachable ?r ?o))

  (:action MoveToHandViewObject
    :parameters (?r - robot ?m - movable)
    :precondition (and (NotBlocked ?m) (HandEmpty ?r) (not (InHandView ?r ?m)))
    :effect (InHandView ?r ?m))

  (:action MoveToBodyViewObject
    :parameters (?r - robot ?m - movable)
    :precondition (and (NotBlocked ?m) (not (Holding ?r ?m)) (not (InView ?r ?m)))
    :effect (InView ?r ?m))

  ; Looking into an object from above means walking up to it: what the robot
  ; could reach before is out of reach afterwards.
  (:action MoveToHandViewObjectFromTop
    :parameters (?r - robot ?m - movable)
    :precondition (and (NotBlocked ?m) (HandEmpty ?r) (not (InHandViewFromTop ?r ?m)))
    :effect (and (InHandViewFromTop ?r ?m) (InHandView ?r ?m)
                 (forall (?o - baseobject) (not (Reachable ?r ?o)))))

  ; A full cup must never be picked: the precondition asks for a known-empty cup.
  (:action PickObjectFromTop
    :parameters (?r - robot ?m - movable ?s - immovable)
    :precondition (and (On ?m ?s) (HandEmpty ?r) (InHandView ?r ?m) (NotInsideAnyContainer ?m)
                       (IsPlaceable ?m) (HasFlatTopSurface ?s)
                       (imply (IsCup ?m) (ContainerEmpty ?m)))
    :effect (and (Holding ?r ?m) (not (On ?m ?s)) (not (HandEmpty ?r))
                 (not (InHandView ?r ?m)) (not (InHandViewFromTop ?r ?m))))

  (:action PickObjectFromContainer
    :parameters (?r - robot ?m - movable ?c - drawer)
    :precondition (and (Inside ?m ?c) (DrawerOpen ?c) (HandEmpty ?r) (InHandView ?r ?m) (IsPlaceable ?m)
                       (imply (IsCup ?m) (ContainerEmpty ?m)))
    :effect (and (Holding ?r ?m) (not (Inside ?m ?c)) (NotInsideAnyContainer ?m) (not (HandEmpty ?r))
                 (not (InHandView ?r ?m))))

  (:action PlaceObjectOnTop
    :parameters (?r - robot ?m - movable ?s - immovable)
    :precondition (and (Holding ?r ?m) (Reachable ?r ?s) (IsPlaceable ?m) (HasFlatTopSurface ?s))
    :effect (and (On ?m ?s) (HandEmpty ?r) (not (Holding ?r ?m))))

  (:action PlaceObjectInside
    :parameters (?r - robot ?m - movable ?c - receptacle)
    :precondition (and (Holding ?r ?m) (Reachable ?r ?c) (IsOpenContainer ?c))
    :effect (and (Inside ?m ?c) (not (NotInsideAnyContainer ?m)) (HandEmpty ?r) (not (Holding ?r ?m))))

  ; What lies in a closed drawer is out of reach; opening it frees it.
  (:action OpenDrawer
    :parameters (?r - robot ?d - drawer)
    :precondition (and (Reachable ?r ?d) (HandEmpty ?r) (not (DrawerOpen ?d)))
    :effect (and (DrawerOpen ?d)
                 (forall (?m - movable) (when (Inside ?m ?d) (NotBlocked ?m)))))

  (:action CloseDrawer
    :parameters (?r - robot ?d - drawer)
    :precondition (and (Reachable ?r ?d) (HandEmpty ?r) (DrawerOpen ?d))
    :effect (and (not (DrawerOpen ?d))
                 (forall (?m - movable) (when (Inside ?m ?d) (not (NotBlocked ?m))))))

  (:action ObserveCupContent
    :parameters (?r - robot ?c - cup ?s - immovable)
    :precondition (and (On ?c ?s) (InHandViewFromTop ?r ?c) (HandEmpty ?r))
    :observe (ContainerEmpty ?c))

  (:action ObserveDrawerContent
    :parameters (?r - robot ?d - drawer)
    :precondition (and (DrawerOpen ?d) (Reachable ?r ?d))
    :observe (ContainerEmpty ?d))

  (:action WeighObject
    :parameters (?r - robot ?b - sealedbox ?s - scale)
    :precondition (and (On ?b ?s) (Reachable ?r ?s) (HandEmpty ?r))
    :observe (ContainerEmpty ?b))

  ; Looking again. A visual fact is read off the cameras at every step; where the belief
  ; holds evidence on one but is not yet sure of it, the robot can turn its body camera to
  ; the object and ask the views afresh. These are bklva's agent-side looks, not operators
  ; of the paper: the baselines and RISE transition lists leave them out, and an
  ; environment answers them by rendering (or showing) the object's view anew.
  (:action ObserveOn
    :parameters (?r - robot ?m - movable ?s - immovable)
    :observe (On ?m ?s))

  (:action ObserveInside
    :parameters (?r - robot ?m - movable ?c - immovable)
    :observe (Inside ?m ?c))

  (:action ObserveNotBlocked
    :parameters (?r - robot ?o - baseobject)
    :observe (NotBlocked ?o))

  (:action ObserveNotInsideAnyContainer
    :parameters (?r - robot ?m - movable)
    :observe (NotInsideAnyContainer ?m))

  ; Looking at a position. An object the agent has seen once may be a phantom (a detector
  ; pointing where nothing is): until its existence is known, the robot may only look at
  ; where it believes the object to be - the body camera turns to that position. It changes
  ; nothing and observes no atom: the views it brings are the evidence. The argument names
  ; the agent's tentative object, whose position it declared; an environment answers from
  ; that position, bound to a body or not. bklva's agent chooses it, never the planner.
  (:action LookAtPosition
    :parameters (?r - robot ?o - baseobject)
    :precondition (and)
    :effect (and)))
