(define (problem smell-2x3)
  (:hidden (monster-at p12))
  (:hidden (monster-at p22)))
