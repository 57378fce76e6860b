// How to move the 3D views, in the words of the participant's device: every element marked
// `data-hints` gets the touch gestures on a touch screen (a coarse pointer, or touch points
// without any fine pointer), else the mouse ones. Run on import.
const MOUSE = 'Drag to orbit, scroll to zoom, right-drag to pan.';
const TOUCH = 'Drag to orbit, pinch to zoom, two-finger drag to pan.';

export function isTouchDevice() {
  const coarse = window.matchMedia && window.matchMedia('(pointer: coarse)').matches;
  const fine = window.matchMedia && window.matchMedia('(any-pointer: fine)').matches;
  return Boolean(coarse || (!fine && (navigator.maxTouchPoints || 0) > 0));
}

export function applyHints(root = document) {
  const touch = isTouchDevice();
  for (const el of root.querySelectorAll('[data-hints]')) {
    el.textContent = touch ? TOUCH : MOUSE;
    el.dataset.hints = touch ? 'touch' : 'mouse';
  }
  return touch;
}

applyHints();
