(define (problem gates-3x2)
  (:hidden (opened p21))
  (:hidden (opened p22)))
