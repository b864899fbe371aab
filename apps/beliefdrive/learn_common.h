// The train / eval commands' front ends: a progress bar and console lines around the library's
// recipes (learn/recipes.h); the command files only declare options.
#pragma once

#include "beliefdrive/learn/recipes.h"

namespace beliefdrive::app {

void RunTrain(learn::TrainRecipeOptions options);
void RunEval(learn::EvalRecipeOptions options);

}  // namespace beliefdrive::app
